"""The robust recipe pooled over training seeds, from the committed test files (seed 0 = run A).

    python docs/results/robust/pooled.py 0 1

The report's Table 3 (``dagger_lightning/report.py``: mean and IQM with their
two-level bootstrap 95% intervals, episodes and laps), once for best.ckpt and once
for last.ckpt. The seeds' test files are one JSON per palette, so each seed's run is
read with ``report.load_run`` and given those files as its evaluation.
"""

import dataclasses
import json
import sys
from pathlib import Path

from dagger_lightning import report
from dagger_lightning.envs import PALETTE_NAMES

HERE = Path(__file__).parent


def seed_run(seed: int, checkpoint: str) -> report.RunData:
    folder, prefix = (HERE / "A", "test") if seed == 0 else (HERE / f"seed{seed}", "eval")
    palettes = {}
    for palette in PALETTE_NAMES:
        path = folder / f"{prefix}_{checkpoint}_{palette}.json"
        if path.is_file():
            palettes[palette] = json.loads(path.read_text())
    return dataclasses.replace(report.load_run(folder), evaluation={"palettes": palettes})


if __name__ == "__main__":
    seeds = [int(s) for s in sys.argv[1:]] or [0, 1]
    for checkpoint in ("best", "last"):
        print(f"### {checkpoint}.ckpt, training seeds {', '.join(map(str, seeds))}\n")
        print("\n".join(report.table_3([seed_run(seed, checkpoint) for seed in seeds])[2:]))
