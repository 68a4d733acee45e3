"""Per architecture, in one run: parameters, training samples/s (batch 64), and
inference ms per frame at batch 1 and 32, plus each one's cost relative to the
feed-forward CNN (and the feed-forward CNN as an ensemble of 3 whole networks,
``--model.ensemble 3 --model.ensemble_trunks true``, at full width and at configs/robust.yaml's
half width); then training samples/s with the speed options (channels-last,
bf16 autocast as ``--trainer.precision bf16-mixed`` uses it, ``torch.compile``),
measured side by side. Part of ``make bench`` (bench/all.py).

    python bench/models.py [--threads 2] [--repeats 20] [--compile]
"""

from __future__ import annotations

import argparse
import contextlib
import time
import warnings

import numpy as np
import torch

from dagger_lightning.models import ARCHITECTURES


def _batch(policy, n: int) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(0)
    heads = policy.action_set.head_sizes
    labels = np.stack([rng.integers(0, k, n) for k in heads], axis=1)
    return {
        "frames": torch.from_numpy(rng.integers(0, 255, (n, 96, 96, 3), dtype=np.uint8)),
        "labels": torch.from_numpy(labels),
        "actions": torch.from_numpy(policy.action_set.decode(labels)),
    }


def timed(fn, repeats: int) -> float:
    """Seconds per call of ``fn`` over ``repeats`` calls, after 3 to warm up."""
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def _train_step(policy, optimiser, batch, autocast=None) -> None:
    """One optimiser step on ``batch``, under ``autocast`` if given."""
    policy.train()
    optimiser.zero_grad()
    with autocast or contextlib.nullcontext():
        loss = policy.model_step(batch, "train")
    loss.backward()
    optimiser.step()


def measure(name: str, repeats: int, **kwargs) -> dict[str, float]:
    torch.manual_seed(0)
    policy = ARCHITECTURES[name](**kwargs)
    optimiser = policy.configure_optimizers()
    batch64 = _batch(policy, 64)
    batch32 = _batch(policy, 32)
    frames1 = batch64["frames"][:1].numpy()
    frames32 = batch64["frames"][:32].numpy()
    return {
        "params": sum(p.numel() for p in policy.parameters()),
        "train_sps": 64 / timed(lambda: _train_step(policy, optimiser, batch64), repeats),
        "act1_ms": timed(lambda: policy.act(frames1), repeats * 5) * 1e3,
        "act32_ms": timed(lambda: policy.act(frames32), repeats) * 1e3 / 32,
        "act32_batch_ms": timed(lambda: policy.act(frames32), repeats) * 1e3,
        "train32_ms": timed(lambda: _train_step(policy, optimiser, batch32), repeats) * 1e3,
    }


VARIANTS = ("fp32", "channels_last", "bf16")


def train_samples_per_second(name: str, variant: str, repeats: int) -> float:
    """Training samples/s (batch 64) of one architecture under one speed option."""
    torch.manual_seed(0)
    policy = ARCHITECTURES[name](channels_last=variant == "channels_last", compile=variant == "compile")
    optimiser = policy.configure_optimizers()
    batch = _batch(policy, 64)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if variant == "bf16" else None

    def step() -> None:
        _train_step(policy, optimiser, batch, autocast)

    if variant == "compile":
        step()  # the compile itself is not what is measured
    return 64 / timed(step, repeats)


def measure_variants(repeats: int, variants: tuple[str, ...]) -> dict[str, dict[str, float]]:
    return {name: {v: train_samples_per_second(name, v, repeats) for v in variants} for name in ARCHITECTURES}


def quiet() -> None:
    warnings.filterwarnings("ignore", message=".*self.trainer.*")  # model_step's self.log outside a Trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile (~30 s of compiling each)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    quiet()
    results = {name: measure(name, args.repeats) for name in ARCHITECTURES}
    results["feedforward x3 trunks"] = measure("feedforward", args.repeats, ensemble=3, ensemble_trunks=True)
    results["robust.yaml: 3 x half"] = measure(
        "feedforward", args.repeats, ensemble=3, ensemble_trunks=True, channels=(8, 16, 32, 64)
    )
    base = results["feedforward"]
    print(f"torch {torch.__version__}, {args.threads} threads, input 48x48 (PilotNet 96x96)")
    header = (
        f"{'architecture':<21} {'params':>9} {'train samples/s':>16} {'act ms/frame b1':>16} "
        f"{'act ms/frame b32':>17} {'act b32 vs FF':>14} {'train b32 vs FF':>16}"
    )
    print(header)
    print("-" * len(header))
    for name, r in results.items():
        print(
            f"{name:<21} {r['params']:>9,} {r['train_sps']:>16.0f} {r['act1_ms']:>16.2f} "
            f"{r['act32_ms']:>17.3f} {r['act32_batch_ms'] / base['act32_batch_ms']:>13.2f}x "
            f"{r['train32_ms'] / base['train32_ms']:>15.2f}x"
        )
    variants = VARIANTS + (("compile",) if args.compile else ())
    speed = measure_variants(args.repeats, variants)
    print("\ntraining samples/s (batch 64) by option, relative to fp32 in brackets")
    print(f"{'architecture':<21}" + "".join(f"{v:>20}" for v in variants))
    for name, row in speed.items():
        print(f"{name:<21}" + "".join(f"{row[v]:>12.0f} ({row[v] / row['fp32']:.2f}x)" for v in variants))


if __name__ == "__main__":
    main()
