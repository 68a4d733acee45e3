"""The training loop at the quickstart's settings: samples/s of the real Trainer loop
(the DataModule reading an on-disk aggregate, the quickstart's feed-forward policy with
its netrand and per-frame standardisation; with the accuracy Metrics logged every step
and AdamW unfused as before, with AdamW unfused only, as now, and under bf16 autocast),
and each piece of the loop beside the form it replaced, alternated in one run (median
of the pairs, and their range):

- the batch read at once (``AggregateDataset.read_batch``) against one ``__getitem__``
  per sample and ``default_collate``;
- the 2x area shrink (``_area_resize``) against ``F.interpolate(mode="area")``, on 64
  frames from uint8;
- the per-frame standardisation in two passes (``_standardised``) against ``Tensor.std``;
- ``seeded_draws`` against ``fork_rng`` + ``torch.manual_seed``, called 60 frames deep
  in the stack, about where Lightning's training step calls it;
- the policy's fused AdamW step against AdamW's default (one loop over the parameters).

Each new form gives the old one's values bit for bit (tests/test_datamodule.py,
tests/test_models.py, tests/test_augment.py), but for the per-frame standardisation
and the fused AdamW, which agree with their old forms to ~2e-7 and ~5e-8.

    python bench/training.py [--threads 2] [--batches 120] [--pairs 5]
    PYTHONPATH=OTHER_CHECKOUT python bench/training.py --loop_only   # the loop of another commit
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
import yaml
from torch.utils.data import default_collate

import dagger_lightning
from dagger_lightning.data import AggregateDataset, AggregatedDataModule, AggregateStore, EpisodeRecord
from dagger_lightning.models import FeedForwardPolicy

QUICKSTART = Path(__file__).resolve().parent.parent / "configs" / "quickstart.yaml"


def quickstart_policy(cls: type[FeedForwardPolicy] = FeedForwardPolicy) -> FeedForwardPolicy:
    """The quickstart's policy, from its config's ``model.init_args``."""
    config = yaml.safe_load(QUICKSTART.read_text())
    return cls(**config["model"]["init_args"])


class _UnfusedAdam(FeedForwardPolicy):
    """The form before: AdamW's default, ~8 tensor ops per parameter tensor."""

    def configure_optimizers(self):
        return torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)


class _StepLogged(_UnfusedAdam):
    """The form before both: each head's accuracy Metric handed to ``self.log`` every step."""

    def model_step(self, batch, stage):
        loss = super().model_step(batch, stage)
        for name, metric in zip(self.action_set.head_names, self.metrics[f"{stage}_acc"]):
            self.log(f"{stage}/acc_{name}", metric, on_step=False, on_epoch=True)
        return loss

    def _log_accuracy(self, stage: str) -> None:
        pass  # Lightning computes and resets the logged Metrics itself


def synthetic_aggregate(root: Path, policy: FeedForwardPolicy, episodes: int = 20, length: int = 500) -> Path:
    """An aggregate of random frames and labels under ``policy``'s action set (the loop's
    cost does not depend on what the pixels show)."""
    store = AggregateStore(root, action_set=asdict(policy.action_set))
    rng = np.random.default_rng(0)
    heads = policy.action_set.head_sizes
    records = [
        EpisodeRecord(
            frames=rng.integers(0, 255, (length, 96, 96, 3), dtype=np.uint8),
            expert_actions=rng.uniform(-1, 1, (length, 3)).astype(np.float32),
            labels=np.stack([rng.integers(0, k, length) for k in heads], axis=1),
            learner_acted=np.zeros(length, dtype=bool),
            seed=seed,
            palette="normal",
            round=0,
        )
        for seed in range(episodes)
    ]
    store.append(records, round_index=0)
    return root


class _Clock(L.Callback):
    """Times the training batches after the first ``warmup``."""

    def __init__(self, warmup: int = 10) -> None:
        self.warmup, self.start, self.samples = warmup, None, 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if batch_idx == self.warmup:
            self.start = time.perf_counter()
        if batch_idx >= self.warmup:
            self.samples += len(batch["frames"])

    def on_train_end(self, trainer, pl_module) -> None:
        self.elapsed = time.perf_counter() - self.start


def loop_samples_per_second(data: Path, batches: int, precision: str, cls=FeedForwardPolicy) -> float:
    """Training samples/s of ``Trainer.fit`` on the aggregate (no validation, no logger)."""
    L.seed_everything(0, verbose=False)
    clock = _Clock()
    trainer = L.Trainer(
        max_epochs=1, limit_train_batches=batches, limit_val_batches=0, num_sanity_val_steps=0,
        logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        accelerator="cpu", devices=1, precision=precision, callbacks=[clock],
    )  # fmt: skip
    trainer.fit(quickstart_policy(cls), AggregatedDataModule(data_dir=str(data), batch_size=64, val_every=10))
    return clock.samples / clock.elapsed


def _deep(depth: int, fn):
    return fn() if depth == 0 else _deep(depth - 1, fn)


def _old_draws(keys: list[int]):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.SeedSequence(keys).generate_state(1)[0]))
        return torch.rand(1)


def _new_draws(keys: list[int]):
    from dagger_lightning.models.base import seeded_draws

    with seeded_draws(keys):
        return torch.rand(1)


def _per_call(fn, calls: int) -> float:
    start = time.perf_counter()
    for i in range(calls):
        fn(i)
    return (time.perf_counter() - start) / calls


def pieces(data: Path, pairs: int) -> dict[str, list[tuple[float, float]]]:
    """Per piece, ``pairs`` alternated (old, new) timings in seconds per unit."""
    # here: --loop_only runs on older checkouts too
    from dagger_lightning.models.base import _FRAME_MIN_STD, _area_resize, _standardised

    arrays = AggregateStore(data).open()
    rows = np.arange(sum(len(m) for _, m in arrays))
    dataset = AggregateDataset(arrays, rows, 2)
    order = np.random.default_rng(0).permutation(len(rows))
    batches = [order[i : i + 64].tolist() for i in range(0, 64 * 60, 64)]
    frames = torch.from_numpy(np.random.default_rng(1).integers(0, 255, (64, 96, 96, 3), dtype=np.uint8))

    def to_unit() -> torch.Tensor:
        return frames.permute(0, 3, 1, 2).float().div_(255.0)

    shrunk = _area_resize(to_unit(), 48)

    adam = {}  # each form's optimiser.step over gradients drawn once
    for form, cls in (("old", _UnfusedAdam), ("new", FeedForwardPolicy)):
        policy = quickstart_policy(cls)
        for parameter in policy.parameters():
            parameter.grad = torch.randn_like(parameter)
        optimiser = policy.configure_optimizers()
        adam[form] = lambda i, step=optimiser.step: step()

    def _old_standardised(x: torch.Tensor) -> torch.Tensor:  # Tensor.std's one pass
        return (x - x.mean(dim=(2, 3), keepdim=True)) / x.std(dim=(2, 3), keepdim=True).clamp_min(_FRAME_MIN_STD)

    forms = {
        "batch read (us/sample)": (
            lambda i: default_collate([dataset[j] for j in batches[i % len(batches)]]),
            lambda i: dataset.read_batch(batches[i % len(batches)]),
            len(batches), 64,
        ),
        "2x area shrink, 64 frames (ms)": (
            lambda i: F.interpolate(to_unit(), size=(48, 48), mode="area"),
            lambda i: _area_resize(to_unit(), 48),
            30, 1,
        ),
        "per-frame standardisation, 64 frames at 48x48 (ms)": (
            lambda i: _old_standardised(shrunk),
            lambda i: _standardised(shrunk),
            30, 1,
        ),
        "AdamW step, the quickstart policy's parameters (ms)": (adam["old"], adam["new"], 50, 1),
        "seeded draws, 60 frames deep (ms)": (
            lambda i: _deep(60, lambda: _old_draws([0, i, 0, 0])),
            lambda i: _deep(60, lambda: _new_draws([0, i, 0, 0])),
            300, 1,
        ),
    }  # fmt: skip
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in forms}
    for _ in range(pairs):
        for name, (old, new, calls, per) in forms.items():
            results[name].append((_per_call(old, calls) / per, _per_call(new, calls) / per))
    return results


def measure(threads: int = 2, batches: int = 120, pairs: int = 5) -> list[tuple[str, str]]:
    """Rows of (measurement, value)."""
    torch.set_num_threads(threads)
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # the Trainer's banner, once per loop
    warnings.filterwarnings("ignore", message=".*(num_workers|does not have many workers|LeafSpec).*")
    rows = []
    with tempfile.TemporaryDirectory() as root:
        data = synthetic_aggregate(Path(root) / "data", quickstart_policy())
        for name, timings in pieces(data, pairs).items():
            scale = 1e6 if "us/" in name else 1e3
            old, new = (np.array(t) * scale for t in zip(*timings))
            ratio = old / new
            rows.append(
                (
                    f"training input: {name}, old / new",
                    f"{np.median(old):.2f} / {np.median(new):.2f} ({np.median(ratio):.2f}x, "
                    f"{ratio.min():.2f}-{ratio.max():.2f}x over {pairs} pairs)",
                )
            )
        loops = {"before": [], "unfused": [], "fp32": [], "bf16": []}
        for _ in range(2):  # alternated: the machine drifts within minutes
            loops["before"].append(loop_samples_per_second(data, batches, "32-true", _StepLogged))
            loops["unfused"].append(loop_samples_per_second(data, batches, "32-true", _UnfusedAdam))
            loops["fp32"].append(loop_samples_per_second(data, batches, "32-true"))
            loops["bf16"].append(loop_samples_per_second(data, batches, "bf16-mixed"))
    before, unfused, fp32, bf16 = (max(v) for v in loops.values())
    rows.append(
        (
            f"training loop samples/s, quickstart FF ({threads} threads): accuracy logged every step "
            "and AdamW unfused (before) / AdamW unfused / fused (now), fp32 / the same, bf16-mixed",
            f"{before:.0f} / {unfused:.0f} / {fp32:.0f} ({fp32 / unfused:.2f}x of unfused) / {bf16:.0f} "
            f"({bf16 / fp32:.2f}x of fp32); best of 2",
        )
    )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batches", type=int, default=120, help="training batches per loop measurement")
    parser.add_argument("--pairs", type=int, default=5, help="alternated (old, new) pairs per piece")
    parser.add_argument(
        "--loop_only",
        action="store_true",
        help="only the loop's fp32 samples/s, once per pair: run it alternately with PYTHONPATH=OTHER_CHECKOUT "
        "and without to compare the loop of two commits",
    )
    args = parser.parse_args()
    if args.loop_only:
        torch.set_num_threads(args.threads)
        logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
        warnings.filterwarnings("ignore", message=".*(num_workers|does not have many workers|LeafSpec).*")
        with tempfile.TemporaryDirectory() as root:
            data = synthetic_aggregate(Path(root) / "data", quickstart_policy())
            speeds = [loop_samples_per_second(data, args.batches, "32-true") for _ in range(args.pairs)]
        print(f"{dagger_lightning.__file__}: {', '.join(f'{v:.0f}' for v in speeds)} samples/s")
        return
    for key, value in measure(args.threads, args.batches, args.pairs):
        print(f"| {key} | {value} |")


if __name__ == "__main__":
    main()
