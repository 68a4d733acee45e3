"""``DAggerCallback``: runs every DAgger round inside one ``Trainer.fit``.

The loop, as the paper's pseudo-code reads::

    on_fit_start          round 0: roll out pi_0 = beta_0 * expert + (1 - beta_0) * learner,
                          label every state with the expert, append to D
    epochs                train on all of D (loaders reload every epochs_per_round epochs)
    every E-th epoch end  validate the pure learner on fixed seeds; keep the best checkpoint
                          round i + 1: roll out pi_{i+1}, label, append to D

Data is appended in ``on_train_epoch_end`` because Lightning rebuilds loaders
before ``on_train_epoch_start`` (Lightning issue #20407). The callback's
``state_dict`` records the committed shards, so ``fit --ckpt_path last`` resumes
in the right round with the same aggregate (shards a crash left behind past the
checkpoint are dropped and collected again, identically, from the same seeds).
Under DDP each rank rolls out its own seeds and writes its own shard; all ranks
then wait and read the same aggregate.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info

from dagger_lightning.dagger.rollout import make_vector_env, rollout, summarise
from dagger_lightning.dagger.schedules import BetaSchedule
from dagger_lightning.data.datamodule import AggregatedDataModule
from dagger_lightning.envs import MAX_EPISODE_STEPS, check_palette
from dagger_lightning.seeds import training_seeds, validation_seeds
from dagger_lightning.visuals import attention_figure, enlarge, write_video

BEST_CHECKPOINT = "best.ckpt"
CHECKPOINT_DIRNAME = "checkpoints"
# Frames of the validation video shown in the attention figure.
_ATTENTION_FRAMES = 4


class DAggerCallback(L.Callback):
    """DAgger's outer loop as a Lightning callback (the ``dagger:`` config section).

    Args:
        rounds: DAgger rounds (collections); training runs ``rounds * epochs_per_round`` epochs.
        epochs_per_round: training epochs on the aggregate after each collection.
        episodes_per_round: episodes collected per round (per rank under DDP).
        max_episode_steps: cap on an episode's steps (CarRacing truncates at 1000).
        validation_episodes: episodes on the fixed validation seeds after each round.
        beta: schedule of the expert's share: ``constant``, ``linear``,
            ``exponential`` or ``first-round-only``.
        beta_value: beta of the ``constant`` schedule (1.0 = behaviour cloning).
        beta_decay: p of the ``exponential`` schedule, beta_i = p ** i.
        reinit_each_round: train from scratch each round instead of warm-starting.
        num_envs: environments rolled out in parallel worker processes.
        palette: the palette of training and validation rollouts.
        seed: run seed; with it the training episodes' env seeds and the mixing
            draws are fixed, so a run is reproducible.
        log_video: log a video of one validation episode per round.
    """

    def __init__(
        self,
        rounds: int = 4,
        epochs_per_round: int = 3,
        episodes_per_round: int = 10,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        validation_episodes: int = 10,
        beta: str = "first-round-only",
        beta_value: float = 1.0,
        beta_decay: float = 0.5,
        reinit_each_round: bool = False,
        num_envs: int = 1,
        palette: str = "normal",
        seed: int = 0,
        log_video: bool = True,
    ) -> None:
        super().__init__()
        for name, value, low in (
            ("epochs_per_round", epochs_per_round, 1),
            ("episodes_per_round", episodes_per_round, 1),
            ("max_episode_steps", max_episode_steps, 1),
            ("validation_episodes", validation_episodes, 1),
            ("num_envs", num_envs, 1),
            ("seed", seed, 0),
        ):
            if value < low:
                raise ValueError(f"dagger.{name} must be at least {low}, got {value}.")
        self.schedule = BetaSchedule(beta, rounds, beta_value, beta_decay)
        self.rounds = rounds
        self.epochs_per_round = epochs_per_round
        self.episodes_per_round = episodes_per_round
        self.max_episode_steps = max_episode_steps
        self.validation_episodes = validation_episodes
        self.reinit_each_round = reinit_each_round
        self.num_envs = num_envs
        self.palette = check_palette(palette)
        self.seed = seed
        self.log_video = log_video
        # Resumable state.
        self.collected_rounds = 0
        self.shards: list[str] = []
        self.best_return = -math.inf
        self.history: list[dict[str, float]] = []
        self.timings = {"rollout_s": 0.0, "validation_s": 0.0}
        self._envs = None

    # -- state ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "collected_rounds": self.collected_rounds,
            "shards": list(self.shards),
            "best_return": self.best_return,
            "history": list(self.history),
            "timings": dict(self.timings),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.collected_rounds = state_dict["collected_rounds"]
        self.shards = list(state_dict["shards"])
        self.best_return = state_dict["best_return"]
        self.history = list(state_dict["history"])
        self.timings = dict(state_dict.get("timings", self.timings))

    # -- helpers -------------------------------------------------------------------
    @staticmethod
    def _datamodule(trainer: L.Trainer) -> AggregatedDataModule:
        dm = trainer.datamodule
        if not isinstance(dm, AggregatedDataModule):
            raise TypeError(
                f"DAggerCallback needs an AggregatedDataModule, got {type(dm).__name__}; "
                "set `data: {class_path: dagger_lightning.data.AggregatedDataModule}`."
            )
        return dm

    def checkpoint_dir(self, trainer: L.Trainer) -> Path:
        return Path(trainer.default_root_dir) / CHECKPOINT_DIRNAME

    def _vector_env(self):
        """The rollout envs, started once per fit (worker start-up costs seconds)."""
        if self._envs is None:
            self._envs = make_vector_env(self.num_envs, self.palette, self.max_episode_steps)
        return self._envs

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if self._envs is not None:
            self._envs.close()
            self._envs = None

    def _log(self, trainer: L.Trainer, metrics: dict[str, float]) -> None:
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)

    # -- hooks ---------------------------------------------------------------------
    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage != "fit":
            return
        self._datamodule(trainer)
        wanted = self.rounds * self.epochs_per_round
        current = trainer.fit_loop.max_epochs
        # Lightning's default is 1000 epochs; a smaller --trainer.max_epochs stops early.
        trainer.fit_loop.max_epochs = wanted if current in (None, -1, 1000) else min(current, wanted)
        trainer.reload_dataloaders_every_n_epochs = self.epochs_per_round

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        store = self._datamodule(trainer).store
        if self.collected_rounds == 0:
            if store.shards():
                raise RuntimeError(
                    f"The data folder {str(store.root)!r} already holds {len(store)} states of another run; "
                    "resume it with --ckpt_path, or start afresh with another --trainer.default_root_dir."
                )
            store.sweep()
            self._collect(trainer, pl_module, 0)
        else:
            if trainer.is_global_zero:
                store.keep_only(self.shards)
            trainer.strategy.barrier()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        epoch = trainer.current_epoch + 1
        if epoch % self.epochs_per_round:
            return
        finished_round = epoch // self.epochs_per_round - 1
        self._validate(trainer, pl_module, finished_round)
        if finished_round + 1 < self.rounds and self.collected_rounds == finished_round + 1:
            if self.reinit_each_round:
                self._reinitialise(trainer, pl_module)
            self._collect(trainer, pl_module, finished_round + 1)

    # -- the two rollouts of a round ---------------------------------------------------
    def _collect(self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int) -> None:
        """Roll out pi_i, label with the expert, append one shard per rank."""
        start = time.perf_counter()
        beta = self.schedule(round_index)
        rank = trainer.global_rank
        seeds = training_seeds(self.seed, round_index, rank, self.episodes_per_round)
        rng = np.random.default_rng([self.seed, round_index, rank])
        results = rollout(
            self._vector_env(),
            seeds,
            policy=pl_module if beta < 1.0 else None,
            beta=beta,
            rng=rng,
            action_set=pl_module.action_set,
            palette=self.palette,
            round_index=round_index,
            keep_frames=True,
            progress=f"round {round_index} rollouts (beta {beta:.2f})" if trainer.is_global_zero else None,
        )
        store = self._datamodule(trainer).store
        entry = store.append([r.record for r in results], round_index, rank)
        trainer.strategy.barrier()
        self.shards = [s["name"] for s in store.shards()]
        self.collected_rounds = round_index + 1
        self.timings["rollout_s"] += time.perf_counter() - start
        stats = summarise(results)
        self._log(
            trainer,
            {
                "dagger/round": round_index,
                "dagger/beta": beta,
                "dagger/dataset_size": len(store),
                "dagger/collected_steps": entry["rows"],
                "dagger/collect_return_mean": stats["return_mean"],
                "dagger/learner_fraction": stats["learner_fraction"],
                "dagger/expert_agreement": stats["expert_agreement"],
            },
        )
        rank_zero_info(
            f"DAgger round {round_index}: beta {beta:.2f}, {entry['rows']} new states "
            f"(learner acted {stats['learner_fraction']:.0%}), aggregate {len(store)} states."
        )

    def _validate(self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int) -> None:
        """Roll out the pure learner on the validation seeds; keep the best checkpoint."""
        start = time.perf_counter()
        results = rollout(
            self._vector_env(),
            validation_seeds(self.validation_episodes),
            policy=pl_module,
            beta=0.0,
            rng=np.random.default_rng(0),
            video_episodes=1 if self.log_video else 0,
            progress=f"round {round_index} validation" if trainer.is_global_zero else None,
        )
        self.timings["validation_s"] += time.perf_counter() - start
        stats = summarise(results)
        improved = stats["return_mean"] > self.best_return
        if improved:
            self.best_return = stats["return_mean"]
        record = {
            "dagger/round": round_index,
            "dagger/beta": self.schedule(round_index),
            "dagger/return_mean": stats["return_mean"],
            "dagger/return_std": stats["return_std"],
            "dagger/return_min": stats["return_min"],
            "dagger/lap_rate": stats["lap_rate"],
            "dagger/expert_agreement_val": stats["expert_agreement"],
            "dagger/best_return": self.best_return,
        }
        self.history.append({k.split("/")[1]: float(v) for k, v in record.items()})
        self._log(trainer, record)
        if improved:
            trainer.save_checkpoint(self.checkpoint_dir(trainer) / BEST_CHECKPOINT)
        if trainer.is_global_zero:
            self._log_media(trainer, pl_module, results[0].video, round_index)
        rank_zero_info(
            f"DAgger round {round_index} validation: return {stats['return_mean']:.1f} "
            f"+- {stats['return_std']:.1f} (min {stats['return_min']:.1f}) over "
            f"{len(results)} episodes{' - new best' if improved else ''}."
        )

    def _log_media(self, trainer: L.Trainer, pl_module: L.LightningModule, video, round_index: int) -> None:
        from lightning.pytorch.loggers import WandbLogger

        loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
        if video is None or not loggers:
            return
        media = Path(trainer.default_root_dir) / "media"
        path = write_video(enlarge(video[::2]), media / f"validation_round{round_index:02d}.mp4")
        for logger in loggers:
            logger.log_video(
                "dagger/validation_video",
                [str(path)],
                step=trainer.global_step,
                format=["mp4"],
            )
        if hasattr(pl_module, "attention_maps"):
            picks = np.linspace(0, len(video) - 1, _ATTENTION_FRAMES).astype(int)
            frames = video[picks]
            maps = pl_module.attention_maps(torch.from_numpy(frames).to(pl_module.device)).cpu().numpy()
            figure = attention_figure(frames, maps, media / f"attention_round{round_index:02d}.png")
            for logger in loggers:
                logger.log_image("dagger/attention", [str(figure)], step=trainer.global_step)

    def _reinitialise(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        for module in pl_module.modules():
            if module is not pl_module and hasattr(module, "reset_parameters"):
                module.reset_parameters()
        pl_module._init_weights()
        trainer.strategy.setup_optimizers(trainer)
