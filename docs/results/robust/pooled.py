"""The robust recipe pooled over training seeds, from the committed test files (seed 0 = run A).

    python docs/results/robust/pooled.py 0 1

Each cell: the mean over every test episode of every seed with its two-level
bootstrap 95% interval (``dagger_lightning/evaluation/intervals.py``), the seed
means, the worst episode and the laps finished.
"""

import json
import sys
from pathlib import Path

import numpy as np

from dagger_lightning.evaluation import intervals

PALETTES = ["normal", "green", "purple", "blue", "color", "color3", "random"]
HERE = Path(__file__).parent


def episodes(seed: int, checkpoint: str, palette: str) -> list[dict] | None:
    if seed == 0:
        path = HERE / "A" / f"test_{checkpoint}_{palette}.json"
    else:
        path = HERE / f"seed{seed}" / f"eval_{checkpoint}_{palette}.json"
    return json.loads(path.read_text())["episodes"] if path.is_file() else None


def cell(seeds: list[int], checkpoint: str, palette: str) -> str:
    runs = [episodes(seed, checkpoint, palette) for seed in seeds]
    if any(run is None for run in runs):
        return "—"
    returns = [[e["return"] for e in run] for run in runs]
    laps = sum(e["lap_finished"] for run in runs for e in run)
    count = sum(len(run) for run in runs)
    means = ", ".join(f"{np.mean(r):.0f}" for r in returns)
    worst = min(min(r) for r in returns)
    return f"{intervals.interval(returns)} (seed means {means}; min {worst:.0f}; {laps}/{count})"


if __name__ == "__main__":
    seeds = [int(s) for s in sys.argv[1:]] or [0, 1]
    for checkpoint in ("best", "last"):
        print(f"| {checkpoint} | " + " | ".join(cell(seeds, checkpoint, p) for p in PALETTES) + " |")
