"""``DAggerCallback``: runs every DAgger round inside one ``Trainer.fit``.

The loop, as the paper's pseudo-code reads::

    on_fit_start          round 0: roll out pi_0 = beta_0 * expert + (1 - beta_0) * learner,
                          label every state with the expert, append to D
    epochs                train on all of D (loaders reload every epochs_per_round epochs)
    every E-th epoch end  validate the pure learner on fixed seeds; keep the best checkpoint
                          round i + 1: roll out pi_{i+1}, label, append to D

``--dagger.method`` swaps the rule of the rollouts (who acts, which states are
labelled: HG-DAgger, EnsembleDAgger, SMILe, forward training; ``methods.py``); the loop stays this one.

Data is appended in ``on_train_epoch_end`` because Lightning rebuilds loaders
before ``on_train_epoch_start`` (Lightning issue #20407).

Crash safety: before a round's first episode the callback writes ``last.ckpt``
(the resume point: weights, optimiser, loops, and ``collecting = i``); each
episode is committed to the store as its own shard the moment it ends. After a
kill, ``fit --ckpt_path last`` restores that point, keeps the episodes the round
already committed and drives only the missing ones, with the same weights and
the same per-episode draws, so the aggregate ends exactly as without the crash.
Every epoch's randomness (shuffling, dropout, jitter) is seeded from
``(seed, epoch)``, so an epoch trained again after a kill trains the same.
Under DDP each rank rolls out its own seeds and writes its own shards; all ranks
then wait and read the same aggregate.
"""

from __future__ import annotations

import json
import math
import random
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn

from dagger_lightning.actions import STEERING_DECODES
from dagger_lightning.dagger.averaging import TRAINING_WEIGHTS, WeightEMA
from dagger_lightning.dagger.methods import (
    ENSEMBLE_RATE,
    HG_DISTANCE,
    HG_HEADING,
    SMILE_ALPHA,
    Perturbed,
    check_perturbation,
    make_method,
)
from dagger_lightning.dagger.rollout import default_num_envs, make_vector_env, rollout, summarise
from dagger_lightning.dagger.schedules import BetaSchedule, check_lr_schedule, round_lr_factor
from dagger_lightning.data.datamodule import AggregatedDataModule
from dagger_lightning.data.store import bytes_bound
from dagger_lightning.envs import FRAME_SHAPE, MAX_EPISODE_STEPS
from dagger_lightning.envs.palettes import check_palettes
from dagger_lightning.faults import crash_point
from dagger_lightning.models.base import (
    constructor_arguments,
    read_checkpoint,
    reads_steering_classes,
    seeded_draws,
    steering_read_as,
)
from dagger_lightning.models.ensemble import mean_state
from dagger_lightning.runfolder import (
    BEST_CHECKPOINT,
    CHECKPOINT_DIRNAME,
    HISTORY_FILE,
    HISTORY_VERSION,
    LAST_CHECKPOINT,
    MEDIA_DIRNAME,
    POLICY_FILE,
    ROUND_CHECKPOINT,
    atomic_write_bytes,
    remove_unfinished_writes,
)
from dagger_lightning.seeds import TEST_BASE, training_seeds, validation_seeds
from dagger_lightning.visuals import attention_figure, enlarge, write_video

# Epoch-level metrics copied from Lightning's logged values into history.json.
_EPOCH_METRICS = {
    "train/loss_epoch": "train_loss",
    "val/loss": "val_loss",
    "val/acc_steer": "val_acc_steer",
    "val/acc_pedal": "val_acc_pedal",
    "val/mae_steer": "val_mae_steer",  # PilotNet's regression
}
# Separates the reinitialisation's draws from the epochs' (both seeded from the run seed).
_REINIT_STREAM = 0x5EED
# The methods whose rollouts the learner itself drives (collect_decode applies to it).
_DECODED_METHODS = ("dagger", "hg-dagger", "ensemble-dagger")
# Frames of the validation video shown in the attention figure.
_ATTENTION_FRAMES = 4
# How the snapshot of the last rounds (snapshot_rounds) and best.ckpt are chosen between.
SNAPSHOT_RULES = ("margin", "always")


def _palette_scores(per_palette: dict[str, list]) -> tuple[dict[str, float], float]:
    """Each validation palette's mean return, and their mean: the selection score, so that a
    policy that holds one palette and loses another does not win."""
    means = {palette: summarise(results)["return_mean"] for palette, results in per_palette.items()}
    return means, float(np.mean(list(means.values())))


def replaces_best(score: float, best: float, margin: float = 0.0) -> bool:
    """Whether a round scoring ``score`` becomes best.ckpt, the best score so far being
    ``best``: above it, or with a margin, no more than ``margin`` under it."""
    return score > best or (margin > 0 and score >= best - margin)


def _check_at_least(low: int, **values: int) -> None:
    for name, value in values.items():
        if value < low:
            raise ValueError(f"dagger.{name} must be at least {low}, got {value}.")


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
        num_envs: environments rolled out in parallel (default: two per available core;
            1 runs the env in this process). A learner on the CPU is shipped to one worker
            process per core, which drives whole episodes; with one on an accelerator each
            env has a worker of its own and the learner infers for all of them here.
        palette: the palette of training rollouts, or a list of them (``[normal, random]``):
            each training episode's palette is then drawn from the list by its seed, so a
            name given twice (``[normal, random, random]``) is drawn twice as often.
        validation_palettes: the palettes validated on, each on its own
            ``validation_episodes`` tracks (default: the training palettes, each once). The best
            checkpoint is the one with the highest mean of the per-palette mean returns
            (the selection score), or see ``selection_margin``.
        validate_from: the first round validated (default 0: every round). Earlier rounds'
            policies are neither driven on the validation tracks nor kept as best.ckpt; their
            history records hold the labels but no return. A recipe whose first rounds are
            never the best (a beta-1 demonstration, say) saves their validation time.
        selection_margin: a round replaces best.ckpt when its selection score is within
            this many points of the best score so far, not only above it: among rounds the
            validation tracks cannot tell apart, the latest (trained on the most of D)
            wins. 0 (the default) keeps the highest-scoring round.
        seed: run seed; with it the training episodes' env seeds and the mixing
            draws are fixed, so a run is reproducible.
        log_video: log a video of one validation episode per round.
        method: who acts and which states the expert labels (``dagger/methods.py``):
            ``dagger`` (beta-mixing, every state labelled), ``hg-dagger``,
            ``ensemble-dagger``, ``smile`` or ``forward-training`` (one network per
            time segment, K = ``rounds`` segments of ceil(max_episode_steps / K)
            steps). A round with beta 1 is the expert's demonstration under every method.
        hg_distance: hg-dagger: the simulated human takes over beyond this distance
            from the centre line, units (the road's half width is 6.7; the expert's
            racing line keeps 2.1 from the edge, so it reaches 4.5 in corners).
        hg_heading: hg-dagger: ... or beyond this heading error, rad; it hands back
            once both are under half their limit.
        ensemble_threshold: ensemble-dagger: the heads' doubt (std of their steering)
            above which the expert acts and labels; default: set each round from
            ``ensemble_rate``.
        ensemble_rate: ensemble-dagger without a threshold: the share of the
            aggregate's states whose doubt passes the threshold (ThriftyDAgger's
            target intervention rate).
        smile_alpha: smile: the new learner's share of the mixture each round.
        collect_decode: how the learner reads its steering head while it drives DAgger's
            rollouts (``argmax``, ``expected`` or ``local``); validation, test and
            evaluation read it as ``--model.steering_decode`` says. Default: the same
            as the model. Under ``dagger``, ``hg-dagger`` and ``ensemble-dagger`` only
            (``smile`` and ``forward-training`` drive copies of earlier learners).
        test_episodes: after each round's validation, also drive the pure learner on
            this many test seeds (from ``seeds.TEST_BASE``) of the first validation
            palette, for the curve of test return against labels; reported only,
            never used to choose anything. 0 (the default) skips it.
        keep_rounds: also write each validated round's policy to ``checkpoints/round{i}.ckpt``
            (weights and hyperparameters, no resume state), so that ``evaluate --ckpt_path``
            can drive an ensemble of the run's rounds. Off by default; not with
            ``forward-training``, whose learner is one network per segment.
        snapshot_rounds: K >= 2: after the last round, the last K validated rounds' kept
            weights (``keep_rounds``; fewer where fewer rounds were validated) drive as one
            policy (per action head the mean of their log-probabilities, as ``evaluate
            --ckpt_path A B ...``) on the validation tracks, and ``snapshot_rule`` says whether
            it or best.ckpt is the run's policy. Either way ``checkpoints/policy.json`` names the
            policy's checkpoints (``evaluate --ckpt_path RUN/checkpoints/policy.json`` drives
            it) and history.json's ``policy`` says why. 0 (the default): the policy is best.ckpt.
        snapshot_rule: ``margin`` (the default): the snapshot is the policy if it scores at
            least best.ckpt's validated score less ``selection_margin``; ``always``: it is the
            policy whatever it scores (it is still validated, for the record).
        average_rounds: K >= 2: after the last round the learner becomes the mean of the
            weights (batch-norm statistics included) of the last K rounds' policies, each
            written to ``checkpoints/round{i}.ckpt`` as its round ends; that one network is
            validated and is best.ckpt (and last.ckpt), whatever the rounds before scored;
            each round{i}.ckpt keeps that round's own weights, with ``keep_rounds`` too.
            0 (the default): best.ckpt is the best-scoring validated round. Rounds must
            warm-start (no ``reinit_each_round``), and not under ``forward-training``.
        perturb_rate: > 0: DART-style steering noise in bursts, in the training rollouts of
            every round and method (``methods.Perturbed``): each step outside a burst starts
            one with this probability (0.002: about two per 1000-step episode). The rule
            labels the states as it would without them. 0 (the default): no bursts.
            Validation, tests and ``evaluate`` are never perturbed.
        perturb_steps: a burst's length in steps (50 steps are one second).
        perturb_scale: a burst adds one offset drawn from U(-perturb_scale, perturb_scale)
            to the executed steering (clipped to [-1, 1]) for its steps.
        ema_decay: in (0, 1): the policy is an exponential moving average of the weights
            along the optimiser's path (``dagger/averaging.py``; 0.999 averages about the last
            1000 steps, warmed up over the first): it drives the rollouts, is validated, and is
            every checkpoint's ``state_dict``, while the optimiser goes on from its own weights.
            0 (the default): the policy is the weights the round ends on. Rounds must warm-start
            (no ``reinit_each_round`` or ``average_rounds``), under ``dagger``, ``hg-dagger`` or
            ``ensemble-dagger``.
        lr_schedule: the learning rate within each round: ``constant`` (the default:
            ``--model.lr`` throughout) or ``cosine`` (from ``--model.lr`` down a half cosine
            towards 0 over the round's optimiser steps, restarting every round;
            ``schedules.round_lr_factor``). A function of the epoch and batch only, so a
            resumed fit steps as the uninterrupted one.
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
        num_envs: int | None = None,
        palette: str | list[str] = "normal",
        validation_palettes: list[str] | None = None,
        seed: int = 0,
        log_video: bool = True,
        method: str = "dagger",
        hg_distance: float = HG_DISTANCE,
        hg_heading: float = HG_HEADING,
        ensemble_threshold: float | None = None,
        ensemble_rate: float = ENSEMBLE_RATE,
        smile_alpha: float = SMILE_ALPHA,
        collect_decode: str | None = None,
        selection_margin: float = 0.0,
        validate_from: int = 0,
        test_episodes: int = 0,
        keep_rounds: bool = False,
        snapshot_rounds: int = 0,
        snapshot_rule: str = "margin",
        average_rounds: int = 0,
        perturb_rate: float = 0.0,
        perturb_steps: int = 10,
        perturb_scale: float = 1.0,
        ema_decay: float = 0.0,
        lr_schedule: str = "constant",
    ) -> None:
        super().__init__()
        _check_at_least(1, epochs_per_round=epochs_per_round, episodes_per_round=episodes_per_round,
                        max_episode_steps=max_episode_steps, validation_episodes=validation_episodes,
                        num_envs=default_num_envs(num_envs))  # fmt: skip
        _check_at_least(0, seed=seed, test_episodes=test_episodes, validate_from=validate_from)
        if not selection_margin >= 0:
            raise ValueError(
                f"--dagger.selection_margin must be at least 0 (points of return), got {selection_margin}."
            )
        self.selection_margin = float(selection_margin)
        self.schedule = BetaSchedule(beta, rounds, beta_value, beta_decay)
        if validate_from >= rounds:  # after the schedule, which checks rounds itself
            raise ValueError(
                f"--dagger.validate_from must be below --dagger.rounds ({rounds}), got {validate_from}: "
                "no round would be validated, so there would be no best.ckpt."
            )
        self.validate_from = validate_from
        self.rounds = rounds
        self.epochs_per_round = epochs_per_round
        self.episodes_per_round = episodes_per_round
        self.max_episode_steps = max_episode_steps
        self.validation_episodes = validation_episodes
        self.reinit_each_round = reinit_each_round
        self.num_envs = default_num_envs(num_envs)
        self.palettes = check_palettes(palette)
        # Each palette validated once, however often the training mixture names it.
        self.validation_palettes = check_palettes(
            validation_palettes or tuple(dict.fromkeys(self.palettes)), distinct=True
        )
        self.seed = seed
        self.log_video = log_video
        self.test_episodes = test_episodes
        self.keep_rounds = keep_rounds
        self.method = make_method(
            method, seed, rounds, max_episode_steps, hg_distance=hg_distance, hg_heading=hg_heading,
            ensemble_threshold=ensemble_threshold, ensemble_rate=ensemble_rate, smile_alpha=smile_alpha,
        )  # fmt: skip
        if collect_decode is not None:
            if collect_decode not in STEERING_DECODES:
                raise ValueError(
                    f"Unknown --dagger.collect_decode {collect_decode!r}; valid: {', '.join(STEERING_DECODES)}."
                )
            if self.method.name not in _DECODED_METHODS:
                raise ValueError(
                    f"--dagger.collect_decode applies under --dagger.method {', '.join(_DECODED_METHODS)}, "
                    f"not {self.method.name} (it drives copies of earlier learners)."
                )
        self.collect_decode = collect_decode
        if (keep_rounds or snapshot_rounds) and self.method.name == "forward-training":
            raise ValueError(
                "--dagger.keep_rounds and --dagger.snapshot_rounds keep one network per round, but forward training "
                "drives a network per segment (best.ckpt holds them all); set them to false and 0 (configs/"
                "quickstart.yaml sets them) or use another --dagger.method."
            )
        if average_rounds != 0 and not 2 <= average_rounds <= rounds:
            raise ValueError(
                f"--dagger.average_rounds must be 0 (off) or from 2 to --dagger.rounds ({rounds}), "
                f"got {average_rounds}."
            )
        if average_rounds and (reinit_each_round or self.method.name == "forward-training"):
            raise ValueError(
                "--dagger.average_rounds averages rounds that warm-start from each other, so it takes neither "
                "--dagger.reinit_each_round nor --dagger.method forward-training; drop one of them."
            )
        self.average_rounds = average_rounds
        if snapshot_rounds != 0 and snapshot_rounds < 2:
            raise ValueError(f"--dagger.snapshot_rounds must be 0 (off) or at least 2, got {snapshot_rounds}.")
        if snapshot_rounds and not keep_rounds:
            raise ValueError(
                "--dagger.snapshot_rounds drives the kept rounds' weights (checkpoints/round{i}.ckpt) as one; "
                "set --dagger.keep_rounds true as well."
            )
        if snapshot_rounds and average_rounds:
            raise ValueError(
                "--dagger.snapshot_rounds and --dagger.average_rounds both make the run's policy of its last "
                "rounds (an ensemble, a mean of weights); set one of them to 0."
            )
        if snapshot_rule not in SNAPSHOT_RULES:
            raise ValueError(f"Unknown --dagger.snapshot_rule {snapshot_rule!r}; valid: {', '.join(SNAPSHOT_RULES)}.")
        self.snapshot_rounds, self.snapshot_rule = snapshot_rounds, snapshot_rule
        if perturb_rate:
            check_perturbation(perturb_rate, perturb_steps, perturb_scale)
        self.perturb_rate, self.perturb_steps, self.perturb_scale = float(perturb_rate), perturb_steps, perturb_scale
        self.ema = WeightEMA(ema_decay) if ema_decay else None  # checks the decay
        if self.ema is not None:
            if reinit_each_round or average_rounds or self.method.name not in _DECODED_METHODS:
                raise ValueError(
                    "--dagger.ema_decay averages the weights of rounds that warm-start from each other, so it takes "
                    "neither --dagger.reinit_each_round nor --dagger.average_rounds, and only --dagger.method "
                    f"{', '.join(_DECODED_METHODS)} (got {self.method.name}); drop one of them."
                )
        self.lr_schedule = check_lr_schedule(lr_schedule)
        # Resumable state.
        self.collected_rounds = 0
        self.collecting: int | None = None  # the round whose resume point is written
        self.shards: list[str] = []
        self.best_return = -math.inf
        self.selected_round: int | None = None  # the round best.ckpt holds
        self.policy: dict[str, Any] | None = None  # after the last round: policy.json's content
        self.history: list[dict[str, float]] = []
        self.epochs: list[dict[str, float]] = []
        self.timings = {"rollout_s": 0.0, "validation_s": 0.0}
        self.labels: dict[int, dict[str, int]] = {}  # per round: labels added, steps the expert drove
        self.test_returns: dict[int, list[float]] = {}  # per round, with test_episodes
        self._fresh_optimiser_after_restore = False  # see _next_round
        self._disk_warned = False  # see _warn_if_the_disk_runs_short
        self._envs = None

    @property
    def ema_decay(self) -> float:
        return self.ema.decay if self.ema is not None else 0.0

    # -- state ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "collected_rounds": self.collected_rounds,
            "collecting": self.collecting,
            "shards": list(self.shards),
            "best_return": self.best_return,
            "selected_round": self.selected_round,
            "policy": self.policy,
            "history": list(self.history),
            "epochs": list(self.epochs),
            "timings": dict(self.timings),
            "method": self.method.state_dict(),
            "method_name": self.method.name,
            "labels": {str(k): v for k, v in self.labels.items()},
            "test_returns": {str(k): v for k, v in self.test_returns.items()},
            "ema_decay": self.ema_decay,
            "ema_updates": self.ema.updates if self.ema is not None else 0,
            "lr_schedule": self.lr_schedule,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.collected_rounds = state_dict["collected_rounds"]
        self.collecting = state_dict.get("collecting")
        self.shards = list(state_dict["shards"])
        self.best_return = state_dict["best_return"]
        self.history = list(state_dict["history"])
        self.policy = state_dict.get("policy")
        self.selected_round = state_dict.get("selected_round")
        if self.selected_round is None:  # a checkpoint from before selection_margin: the first best-scoring round
            scored = [r for r in self.history if r.get("selection_score", r.get("return_mean")) == self.best_return]
            self.selected_round = int(scored[0]["round"]) if scored else None
        self.epochs = list(state_dict.get("epochs", []))
        self.timings = dict(state_dict.get("timings", self.timings))
        stored = state_dict.get("method_name", self.method.name)  # older checkpoints do not say
        if stored != self.method.name:
            raise ValueError(
                f"This run was trained with --dagger.method {stored}; resume it with that method, "
                f"not {self.method.name}."
            )
        self.method.load_state_dict(state_dict.get("method", {}))
        self.labels = {int(k): dict(v) for k, v in state_dict.get("labels", {}).items()}
        self.test_returns = {int(k): list(v) for k, v in state_dict.get("test_returns", {}).items()}
        stored_decay = state_dict.get("ema_decay", 0.0)  # older checkpoints: no average
        if stored_decay != self.ema_decay:
            raise ValueError(
                f"This run was trained with --dagger.ema_decay {stored_decay}; resume it with that value, "
                f"not {self.ema_decay}."
            )
        if self.ema is not None:
            self.ema.updates = state_dict["ema_updates"]
        # The optimiser's restored learning rate is the schedule's last, so another schedule would go on from it.
        stored_schedule = state_dict.get("lr_schedule", "constant")
        if stored_schedule != self.lr_schedule:
            raise ValueError(
                f"This run was trained with --dagger.lr_schedule {stored_schedule}; resume it with that schedule, "
                f"not {self.lr_schedule}."
            )

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        # With ema_decay, the checkpoint's policy is the average and the optimiser's weights ride along.
        if self.ema is not None and self.ema.average is not None:
            checkpoint["state_dict"], checkpoint[TRAINING_WEIGHTS] = self.ema.policy_and_training(
                checkpoint["state_dict"]
            )

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        # Lightning has loaded the state_dict (the average) into the module; the optimiser goes on from its own.
        if TRAINING_WEIGHTS in checkpoint:
            if self.ema is not None:
                self.ema.load(checkpoint["state_dict"], pl_module)
            pl_module.load_state_dict(checkpoint[TRAINING_WEIGHTS])

    def _policy_weights(self, pl_module: L.LightningModule):
        """The weights the run's policy is for the block: the average under ema_decay, else the module's own."""
        return self.ema.swapped_in(pl_module) if self.ema is not None else nullcontext()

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

    def _save_resume_point(self, trainer: L.Trainer) -> None:
        """Write ``last.ckpt`` where ``ModelCheckpoint(save_last=True)`` does, so ``--ckpt_path last`` finds it."""
        for callback in trainer.checkpoint_callbacks:
            if callback.save_last and callback.dirpath:
                path = str(Path(callback.dirpath) / f"{callback.CHECKPOINT_NAME_LAST}{callback.FILE_EXTENSION}")
                # ModelCheckpoint has no public way to be told of a last.ckpt written for it; without
                # this it would version its next one (last-v1.ckpt) instead of overwriting this file.
                callback.last_model_path = path
                break
        else:
            path = str(self.checkpoint_dir(trainer) / LAST_CHECKPOINT)
        trainer.save_checkpoint(path, weights_only=False)  # the full state: a resume point

    def _vector_env(self, pl_module: L.LightningModule):
        """The rollout envs, started once per fit (worker start-up costs seconds). A learner on
        the CPU is shipped to the workers, which drive whole episodes; one on an accelerator
        stays here and infers for all of them at once."""
        if self._envs is None or getattr(self._envs, "closed", False):  # closed by a worker's failure
            inference = "workers" if pl_module.device.type == "cpu" else "main"
            self._envs = make_vector_env(self.num_envs, self.palettes, self.max_episode_steps, inference=inference)
        return self._envs

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            self._log_best_checkpoint(trainer)

    def _log_best_checkpoint(self, trainer: L.Trainer) -> None:
        """best.ckpt as a W&B model artefact, with the run's settings, its validation score and the
        run's policy (policy.json and, for a snapshot, its rounds' files)."""
        from lightning.pytorch.loggers import WandbLogger

        best = self.checkpoint_dir(trainer) / BEST_CHECKPOINT
        loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
        if not best.is_file() or not loggers:
            return
        import wandb

        history = json.loads((Path(trainer.default_root_dir) / HISTORY_FILE).read_text())
        score = self._selected_score()
        for logger in loggers:
            artifact = wandb.Artifact(
                f"policy-{logger.experiment.id}",
                type="model",
                description=f"{history['model']}: round {self.selected_round}, validation score {score:.1f}",
                metadata={
                    "model": history["model"],
                    "hparams": history["hparams"],
                    "dagger": history["dagger"],
                    "best_score": score,
                    "selected_round": self.selected_round,
                    "policy": self.policy,
                },  # fmt: skip
            )
            artifact.add_file(str(best), name=BEST_CHECKPOINT)
            # The run's policy, where it is a snapshot of rounds: their files and policy.json beside best.ckpt.
            for name in [n for n in (self.policy or {}).get("checkpoints", []) if n != BEST_CHECKPOINT]:
                artifact.add_file(str(self.checkpoint_dir(trainer) / name), name=name)
            if self.policy is not None:
                artifact.add_file(str(self.checkpoint_dir(trainer) / POLICY_FILE), name=POLICY_FILE)
            logger.experiment.log_artifact(artifact, aliases=["best"])

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if self._envs is not None:
            self._envs.close()
            self._envs = None

    def _write_history(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """``history.json`` in the run folder: what the run is, and its metrics so far."""
        if not trainer.is_global_zero:
            return
        hparams = constructor_arguments(pl_module.hparams)
        if getattr(pl_module, "trunk_spec", lambda: None)() is not None:  # injected: not a hyperparameter
            hparams["trunk"] = pl_module.trunk_spec()
        body = {
            "version": HISTORY_VERSION,
            "model": type(pl_module).__name__,
            "hparams": hparams,
            "dagger": {
                "rounds": self.rounds,
                "epochs_per_round": self.epochs_per_round,
                "episodes_per_round": self.episodes_per_round,
                "max_episode_steps": self.max_episode_steps,
                "validation_episodes": self.validation_episodes,
                "beta": self.schedule.name,
                "beta_value": self.schedule.value,
                "beta_decay": self.schedule.decay,
                "palette": list(self.palettes),
                "validation_palettes": list(self.validation_palettes),
                "seed": self.seed,
                "method": self.method.name,
                "selection_margin": self.selection_margin,
                "validate_from": self.validate_from,
                "average_rounds": self.average_rounds,
                "snapshot_rounds": self.snapshot_rounds,
                "snapshot_rule": self.snapshot_rule,
                "ema_decay": self.ema_decay,
                "lr_schedule": self.lr_schedule,
                "collect_decode": (self.collect_decode or hparams.get("steering_decode"))
                if reads_steering_classes(pl_module)
                else None,  # fmt: skip
                "devices": trainer.world_size,
            },
            "finished": len(self.history) >= self.rounds,
            "policy": self.policy,
            "rounds": self.history,
            "epochs": self.epochs,
            "labels": [{"round": k, **v} for k, v in sorted(self.labels.items())],
            "test_returns": [{"round": k, "returns": v} for k, v in sorted(self.test_returns.items())],
            "timings": self.timings,
        }
        data = json.dumps(body, indent=1, default=float).encode()
        atomic_write_bytes(Path(trainer.default_root_dir) / HISTORY_FILE, lambda f: f.write(data))

    def _log(self, trainer: L.Trainer, metrics: dict[str, float]) -> None:
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)

    # -- hooks ---------------------------------------------------------------------
    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage != "fit":
            return
        self._datamodule(trainer)
        self.method.check(pl_module)
        if hasattr(pl_module, "augmentation_seed"):  # PolicyModule's augmentations draw from the run's seed
            pl_module.augmentation_seed = self.seed
        if self.collect_decode is not None and not reads_steering_classes(pl_module):
            raise ValueError(
                f"--dagger.collect_decode {self.collect_decode} reads a steering head's classes; "
                f"{type(pl_module).__name__} regresses its action and has none (leave collect_decode unset)."
            )
        wanted = self.rounds * self.epochs_per_round
        current = trainer.fit_loop.max_epochs
        # Lightning has no public "was max_epochs set?": an unset one reads as its default,
        # 1000 (or None/-1). Those mean "every round"; a smaller --trainer.max_epochs stops early.
        trainer.fit_loop.max_epochs = wanted if current in (None, -1, 1000) else min(current, wanted)
        # The aggregate grows once a round, but the loaders are rebuilt every epoch (~80 ms for
        # the quickstart's 70 episodes, train and val). Lightning counts its interval from the
        # last rebuild, and a run resumed from a round's resume point (written inside an epoch's
        # end) rebuilt one epoch early: with every epochs_per_round, each later round's first
        # epoch trained on the aggregate without that round.
        trainer.reload_dataloaders_every_n_epochs = 1

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        store = self._datamodule(trainer).store
        if trainer.is_global_zero:  # a checkpoint write a kill cut short (the old file, if any, is whole)
            remove_unfinished_writes(self.checkpoint_dir(trainer), "*.ckpt")
        if self.collected_rounds == 0 and self.collecting is None:
            if store.shards():
                raise RuntimeError(
                    f"The data folder {str(store.root)!r} already holds {len(store)} states of another run; "
                    "resume it with --ckpt_path last, or start afresh with another --trainer.default_root_dir."
                )
            store.sweep()
            self._collect(trainer, pl_module, 0)
            return
        # Resuming: D is what the checkpoint committed, plus the episodes the round
        # being collected had finished before the crash.
        # A checkpoint written after a round's validation and before the next round's
        # collection (a finished run given more --dagger.rounds, or best.ckpt) goes on by
        # collecting that round. The checkpoint itself is its resume point: Lightning
        # restores the loops and optimisers only after this hook, so none is written here.
        extending = self.collecting is None and len(self.history) == self.collected_rounds < self.rounds
        if trainer.is_global_zero:
            keep = set(self.shards) | {s["name"] for s in store.shards() if s.get("source") == "human"}  # `drive`
            unfinished = self.collected_rounds if extending else self.collecting  # extending: collecting is None
            if unfinished is not None:
                keep |= {s["name"] for s in store.shards() if s["round"] == unfinished}
            store.keep_only(sorted(keep))
        trainer.strategy.barrier()
        if self.collecting is not None:
            self._next_round(trainer, pl_module, self.collecting, resumed=True)
        elif extending:
            self._next_round(trainer, pl_module, self.collected_rounds, resumed=True)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # The epoch's draws depend on (seed, epoch) only, not on what ran before in this process.
        state = np.random.SeedSequence([self.seed, trainer.current_epoch]).generate_state(2)
        torch.manual_seed(int(state[0]))
        np.random.seed(int(state[1]))
        random.seed(int(state[1]))

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                             batch_idx: int) -> None:  # fmt: skip
        # Set here rather than by a torch LR scheduler: a round's step count grows with D, and only
        # this callback knows where rounds begin. torch's own schedulers keep the base in "initial_lr" too.
        if self.lr_schedule == "constant":
            return
        batches = trainer.num_training_batches
        step = (trainer.current_epoch % self.epochs_per_round) * batches + batch_idx
        factor = round_lr_factor(self.lr_schedule, step, self.epochs_per_round * batches)
        for optimizer in trainer.optimizers:
            for group in optimizer.param_groups:
                group["lr"] = group.setdefault("initial_lr", group["lr"]) * factor

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, *args: Any) -> None:
        if self.ema is not None:
            self.ema.update(pl_module)
        crash_point("train-batch")

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.ema is not None and self.ema.average is not None and not self.ema.swapped:  # the held-out loss too
            self.ema.swap(pl_module)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.ema is not None and self.ema.swapped:
            self.ema.swap(pl_module)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._record_epoch(trainer)
        epoch = trainer.current_epoch + 1
        if epoch % self.epochs_per_round == 0:
            self.end_of_round(trainer, pl_module, epoch // self.epochs_per_round - 1)
        self._write_history(trainer, pl_module)

    def end_of_round(self, trainer: L.Trainer, pl_module: L.LightningModule, i: int) -> None:
        """DAgger once pi_i has trained on D_i (Ross et al. 2011, Algorithm 3.1):

        1. validate pi_i on the validation tracks; keep it as best.ckpt if it scores best;
        2. if rounds remain, roll out pi_{i+1} = beta_{i+1} * expert + (1 - beta_{i+1}) * pi_i,
           let the expert label every visited state, and append them: D_{i+1} = D_i + D;
           the loaders reload D_{i+1} before the next epoch. (Under ``--dagger.method``
           the method's rule says who drives and which states the expert labels.)

        Under ``--dagger.ema_decay`` pi_i is the average of the weights along the optimiser's path.
        """
        if self.average_rounds and i >= self.rounds - self.average_rounds:
            trainer.save_checkpoint(self.checkpoint_dir(trainer) / ROUND_CHECKPOINT.format(i), weights_only=True)
            if i == self.rounds - 1:
                self._average(trainer, pl_module)
        if i >= self.validate_from or self._averaged(i):
            with self._policy_weights(pl_module):
                self._validate(trainer, pl_module, i)
        else:
            self._append_history(self._round_record(trainer, i))
        if i == self.rounds - 1:
            self._choose_policy(trainer, pl_module)
        self._write_history(trainer, pl_module)  # before the rollouts, which a kill may cut short
        if i + 1 < self.rounds and self.collected_rounds == i + 1:
            self._next_round(trainer, pl_module, i + 1)

    def _averaged(self, round_index: int) -> bool:
        """Whether the policy validated after ``round_index`` is the rounds' average (``average_rounds``)."""
        return bool(self.average_rounds) and round_index == self.rounds - 1

    def _average(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """The learner's weights replaced by the mean of the last ``average_rounds`` rounds' (their files)."""
        first = self.rounds - self.average_rounds
        paths = [self.checkpoint_dir(trainer) / ROUND_CHECKPOINT.format(i) for i in range(first, self.rounds)]
        pl_module.load_state_dict(mean_state([read_checkpoint(path)["state_dict"] for path in paths]))
        rank_zero_info(f"DAgger: the learner is now the mean of rounds {first}-{self.rounds - 1}'s weights.")

    def _record_epoch(self, trainer: L.Trainer) -> None:
        epoch = trainer.current_epoch
        record = {"epoch": float(epoch), "round": float(epoch // self.epochs_per_round)}
        if trainer.optimizers:  # the rate of the epoch's last step (--dagger.lr_schedule)
            record["lr"] = float(trainer.optimizers[0].param_groups[0]["lr"])
        for key, name in _EPOCH_METRICS.items():
            if key in trainer.callback_metrics:
                record[name] = float(trainer.callback_metrics[key])
        self.epochs.append(record)

    def _next_round(self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int,
                    resumed: bool = False) -> None:  # fmt: skip
        """Collect round ``round_index`` with pi_i (the weights trained on D so far), then, with
        ``reinit_each_round``, start the next training from fresh weights."""
        with self._policy_weights(pl_module):
            self._collect(trainer, pl_module, round_index, resumed=resumed)
        if self.reinit_each_round and round_index > 0:
            self._reinitialise(trainer, pl_module, round_index)
            # From on_fit_start, Lightning then restores the checkpoint's optimiser state into the
            # fresh optimiser; on_train_start makes it fresh again, as the uninterrupted run's is.
            self._fresh_optimiser_after_restore = resumed

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._fresh_optimiser_after_restore:
            trainer.strategy.setup_optimizers(trainer)
            self._fresh_optimiser_after_restore = False

    # -- the two rollouts of a round ---------------------------------------------------
    def _collect(
        self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int, resumed: bool = False
    ) -> None:
        """Roll out pi_i, label with the expert, commit each episode as its own shard."""
        start = time.perf_counter()
        if not resumed:  # the resume point: this round, these weights, nothing of it committed yet
            self.collecting = round_index
            self._save_resume_point(trainer)
            crash_point("resume-point")
        beta = self.schedule(round_index)
        rank = trainer.global_rank
        datamodule = self._datamodule(trainer)
        store = datamodule.store
        if round_index == 0 and datamodule.minari_dataset is not None:  # D_0 is the dataset, not rollouts
            seeds, todo = [], []
            if trainer.is_global_zero:
                from dagger_lightning.data.minari_io import import_dataset

                import_dataset(datamodule.minari_dataset, store, pl_module.action_set)
        else:
            seeds = training_seeds(self.seed, round_index, rank, self.episodes_per_round)
            committed = {s["name"] for s in store.shards() if s["rank"] == rank}
            todo = [i for i in range(len(seeds)) if store.shard_name(round_index, rank, i) not in committed]
            if len(todo) < len(seeds):
                rank_zero_info(f"DAgger round {round_index}: {len(seeds) - len(todo)} episodes kept from before "
                               "the crash.")  # fmt: skip
            self._warn_if_the_disk_runs_short(store, round_index, len(todo), trainer.world_size)

        def commit(position: int, result) -> None:
            if result.record is not None:  # None: a gated method labelled nothing in the episode
                store.append([result.record], round_index, rank, episode_index=todo[position])
            crash_point("episode-committed")

        with steering_read_as(pl_module, self.collect_decode):
            results = rollout(
                self._vector_env(pl_module),
                [seeds[i] for i in todo],
                policy=pl_module if beta < 1.0 else None,
                beta=beta,
                mix_seed=(self.seed, round_index, rank),
                action_set=pl_module.action_set,
                round_index=round_index,
                keep_frames=True,
                progress=f"round {round_index} rollouts ({self._describe(beta)})" if trainer.is_global_zero else None,
                on_episode=commit,
                rule=self._collection_rule(round_index, beta, pl_module, store),
            )
        trainer.strategy.barrier()
        shards = store.shards()  # every rank's, read once
        self.shards = [s["name"] for s in shards]
        self.collected_rounds = round_index + 1
        self.collecting = None
        self.timings["rollout_s"] += time.perf_counter() - start
        self._log_collection(trainer, round_index, beta, shards, results)

    def _warn_if_the_disk_runs_short(self, store, round_index: int, episodes: int, world_size: int = 1) -> None:
        """Warn once a fit when the rounds left to collect (``episodes`` of this round, then every
        later round's) could write more states than the store's disk has free. A full disk stops the
        fit with its data intact, but perhaps hours in; the warning comes while there is time to act.
        Every rank writes into the same store folder, so the other ``world_size - 1`` ranks' rounds
        count too, each with its whole round still to drive (what they have kept is theirs to know)."""
        if self._disk_warned:
            return
        later = (self.rounds - round_index - 1) * self.episodes_per_round
        others = (world_size - 1) * (self.episodes_per_round + later)
        need = bytes_bound(episodes + later + others, self.max_episode_steps, FRAME_SHAPE)
        free = store.free_bytes()
        if need > free:
            self._disk_warned = True
            rank_zero_warn(
                f"DAgger rounds {round_index}-{self.rounds - 1} may write up to {need / 1e9:.2f} GB of states to "
                f"{str(store.root)!r}, and {free / 1e9:.2f} GB is free there: if the disk fills, the fit stops with "
                "everything written kept, and `fit --ckpt_path last` goes on once space is freed."
            )

    def _collection_rule(self, round_index: int, beta: float, pl_module, store):
        """The method's rule for the round's training rollouts, with steering bursts if asked for."""
        rule = self.method.rule(round_index, beta, pl_module, store)
        if not self.perturb_rate:
            return rule
        return Perturbed(rule, self.perturb_rate, self.perturb_steps, self.perturb_scale)

    def _log_collection(self, trainer: L.Trainer, round_index: int, beta: float, shards, results) -> None:
        """The round's label counts (history and loggers) and its rollouts' statistics."""
        store = self._datamodule(trainer).store
        new_rows = sum(s["rows"] for s in shards if s["round"] == round_index and s["rank"] == trainer.global_rank)
        dataset_size = sum(s["rows"] for s in shards)
        labels, expert_steps = store.round_counts(round_index)  # every rank's, kept episodes included
        self.labels[round_index] = {"labels": labels, "expert_steps": expert_steps,
                                    **self.method.round_metrics(round_index)}  # fmt: skip
        metrics = {
            "dagger/round": round_index,
            "dagger/beta": beta,
            "dagger/dataset_size": dataset_size,
            "dagger/collected_steps": new_rows,
            "dagger/labels": labels,
            "dagger/expert_steps": expert_steps,
            **{f"dagger/{k}": v for k, v in self.method.round_metrics(round_index).items()},
        }
        if results:  # statistics of the episodes driven in this process
            stats = summarise(results)
            metrics["dagger/collect_return_mean"] = stats["return_mean"]
            metrics["dagger/learner_fraction"] = stats["learner_fraction"]
            metrics["dagger/expert_agreement"] = stats["expert_agreement"]
            metrics["dagger/collect_wrong_way_fraction"] = stats["wrong_way_fraction"]
            if self.perturb_rate:
                metrics["dagger/perturbed_fraction"] = sum(r.perturbed_steps for r in results) / stats["steps"]
        self._log(trainer, metrics)
        rank_zero_info(
            f"DAgger round {round_index}: {self._describe(beta)}, {labels} labels ({expert_steps} expert-driven), "
            f"aggregate {dataset_size} states."
        )

    def _describe(self, beta: float) -> str:
        return f"beta {beta:.2f}" if self.method.name == "dagger" or beta >= 1.0 else self.method.name

    def _validate(self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int) -> None:
        """Roll out the pure learner on the validation seeds of every validation palette; keep the best.

        The score is the mean of the per-palette mean returns, so a checkpoint that
        holds one palette and loses another does not win.
        """
        learner = self.method.learner(pl_module)
        per_palette = self._validation_rollouts(trainer, pl_module, learner, f"round {round_index}", self.log_video)
        results = [r for palette_results in per_palette.values() for r in palette_results]
        stats = summarise(results)
        palette_means, score = _palette_scores(per_palette)
        averaged = self._averaged(round_index)  # the run's policy: best.ckpt whatever it scores
        improved = averaged or replaces_best(score, self.best_return, self.selection_margin)
        if improved:
            self.best_return = score if averaged else max(score, self.best_return)
            self.selected_round = round_index
        record = {
            **self._round_record(trainer, round_index),
            "dagger/return_mean": stats["return_mean"],
            "dagger/return_std": stats["return_std"],
            "dagger/return_min": stats["return_min"],
            "dagger/lap_rate": stats["lap_rate"],
            "dagger/stalled_rate": stats["stalled_rate"],
            "dagger/expert_agreement_val": stats["expert_agreement"],
            "dagger/selection_score": score,
            "dagger/best_return": self.best_return,
        }
        if self.selected_round is not None:
            record["dagger/selected_round"] = self.selected_round
        if averaged:
            record["dagger/averaged_rounds"] = self.average_rounds
        if len(per_palette) > 1:
            for palette, palette_mean in palette_means.items():
                record[f"dagger/return_{palette}"] = palette_mean
        if self.test_episodes:
            record["dagger/test_return_mean"] = self._test(trainer, learner, round_index)
        self._append_history(record)
        self._log(trainer, record)
        if improved:
            trainer.save_checkpoint(self.checkpoint_dir(trainer) / BEST_CHECKPOINT, weights_only=False)
        if self.keep_rounds and not averaged:  # averaged: round{i}.ckpt holds the round's own weights
            path = self.checkpoint_dir(trainer) / ROUND_CHECKPOINT.format(round_index)
            trainer.save_checkpoint(path, weights_only=True)
        if trainer.is_global_zero:
            self._log_media(trainer, pl_module, results[0].video, round_index)
        by_palette = ", ".join(f"{p} {m:.1f}" for p, m in palette_means.items())
        rank_zero_info(
            f"DAgger round {round_index} validation: return {stats['return_mean']:.1f} "
            f"+- {stats['return_std']:.1f} (min {stats['return_min']:.1f}) over "
            f"{len(results)} episodes ({by_palette}){' - kept as best.ckpt' if improved else ''}."
        )

    def _validation_rollouts(self, trainer: L.Trainer, pl_module: L.LightningModule, policy, label: str,
                             video: bool = False) -> dict[str, list]:  # fmt: skip
        """``policy`` on the validation seeds of every validation palette (a video of the first episode)."""
        start = time.perf_counter()
        per_palette = {}
        for i, palette in enumerate(self.validation_palettes):
            per_palette[palette] = rollout(
                self._vector_env(pl_module),
                validation_seeds(self.validation_episodes),
                policy=policy,
                beta=0.0,
                palette=palette,
                video_episodes=1 if video and i == 0 else 0,
                progress=f"{label} validation ({palette})" if trainer.is_global_zero else None,
            )
        self.timings["validation_s"] += time.perf_counter() - start
        return per_palette

    def _selected_score(self) -> float:
        """The validation score of the round best.ckpt holds (``best_return`` where no record says)."""
        kept = [r for r in self.history if r.get("round") == self.selected_round and "selection_score" in r]
        return kept[0]["selection_score"] if kept else self.best_return

    def _choose_policy(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """After the last round: the run's policy, named in ``checkpoints/policy.json``.

        best.ckpt, unless ``snapshot_rounds``: then the last validated rounds' kept weights
        drive as one on the validation tracks, scored as a round is, and are the policy if
        they score at least best.ckpt's validated score less ``selection_margin`` (or
        whatever they score, under ``snapshot_rule: always``).
        """
        policy: dict[str, Any] = {"checkpoints": [BEST_CHECKPOINT]}
        validated = [int(r["round"]) for r in self.history if "selection_score" in r]
        members = validated[-self.snapshot_rounds :] if self.snapshot_rounds else []
        if len(members) >= 2:
            from dagger_lightning.dagger.methods import load_learner
            from dagger_lightning.models.ensemble import EnsemblePolicy

            names = [ROUND_CHECKPOINT.format(i) for i in members]
            snapshot = EnsemblePolicy([load_learner(self.checkpoint_dir(trainer) / name) for name in names])
            label = f"rounds {members[0]}-{members[-1]} as one"
            _, score = _palette_scores(self._validation_rollouts(trainer, pl_module, snapshot, label))
            best = self._selected_score()
            kept = self.snapshot_rule == "always" or score >= best - self.selection_margin
            policy = {
                "checkpoints": names if kept else [BEST_CHECKPOINT],
                "snapshot_rounds": members,
                "snapshot_score": score,
                "best_score": best,
                "snapshot_rule": self.snapshot_rule,
                "selection_margin": self.selection_margin,
            }
            self._log(trainer, {"dagger/snapshot_score": score, "dagger/snapshot_kept": float(kept)})
            rank_zero_info(
                f"DAgger: {label} scored {score:.1f} on the validation tracks against best.ckpt's {best:.1f} "
                f"(round {self.selected_round}); the policy is {' + '.join(policy['checkpoints'])}."
            )
        self.policy = policy
        if trainer.is_global_zero:
            data = json.dumps(policy, indent=1).encode()
            atomic_write_bytes(self.checkpoint_dir(trainer) / POLICY_FILE, lambda f: f.write(data))

    def _round_record(self, trainer: L.Trainer, round_index: int) -> dict[str, float]:
        """What every round's history record holds, validated or not."""
        return {
            "dagger/round": round_index,
            "dagger/beta": self.schedule(round_index),
            "dagger/dataset_size": len(self._datamodule(trainer).store),
            # The expert labels pi_i has trained on: the x axis of label efficiency.
            "dagger/labels_total": sum(v["labels"] for r, v in self.labels.items() if r <= round_index),
        }

    def _append_history(self, record: dict[str, float]) -> None:
        """A round's logged record as its history entry: the names without ``dagger/``, as floats."""
        self.history.append({k.split("/")[1]: float(v) for k, v in record.items()})

    def _test(self, trainer: L.Trainer, learner, round_index: int) -> float:
        """pi_i on the test seeds: a point of the labels-vs-return curve, never a selection criterion."""
        start = time.perf_counter()
        results = rollout(
            self._vector_env(trainer.lightning_module),
            [TEST_BASE + i for i in range(self.test_episodes)],
            policy=learner,  # the validated learner (a forward-training one is built once a round)
            beta=0.0,
            palette=self.validation_palettes[0],
            progress=f"round {round_index} test ({self.validation_palettes[0]})" if trainer.is_global_zero else None,
        )
        self.timings["test_s"] = self.timings.get("test_s", 0.0) + time.perf_counter() - start
        self.test_returns[round_index] = [float(r.episode_return) for r in results]
        return float(np.mean(self.test_returns[round_index]))

    def _log_media(self, trainer: L.Trainer, pl_module: L.LightningModule, video, round_index: int) -> None:
        from lightning.pytorch.loggers import WandbLogger

        loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
        if video is None or not loggers:
            return
        media = Path(trainer.default_root_dir) / MEDIA_DIRNAME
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

    def _reinitialise(self, trainer: L.Trainer, pl_module: L.LightningModule, round_index: int) -> None:
        """Fresh weights drawn from (seed, round) alone, so a resumed run draws the same ones."""
        with seeded_draws([self.seed, round_index, _REINIT_STREAM]):
            for module in pl_module.modules():
                if module is not pl_module and hasattr(module, "reset_parameters"):
                    module.reset_parameters()
            pl_module.init_weights()
        # Fresh weights need a fresh optimiser (AdamW's moments belong to the old ones). Lightning's
        # public route, configure_optimizers, returns one but does not install it in the trainer.
        trainer.strategy.setup_optimizers(trainer)
