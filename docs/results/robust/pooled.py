"""The robust recipe pooled over training seeds, from the committed test files.

    python docs/results/robust/pooled.py 0 1                  # argmax steering: seed 0 = run A, seed 1
    python docs/results/robust/pooled.py --decode expected 0  # steering_decode expected (the default since)
    python docs/results/robust/pooled.py --variant collect-decoupled 0 1  # the runs under robust/NAME/seedS

The report's Table 3 (``dagger_lightning/report.py``: mean and IQM with their
two-level bootstrap 95% intervals, episodes and laps), once for best.ckpt and once
for last.ckpt. The seeds' test files are one JSON per palette, so each seed's run is
read with ``report.load_run`` and given those files as its evaluation.
"""

import argparse
import dataclasses
import json
from pathlib import Path

from dagger_lightning import report
from dagger_lightning.envs import TEST_PALETTES

HERE = Path(__file__).parent


def seed_folder(seed: int, decode: str, variant: str | None = None) -> tuple[Path, str]:
    """(folder, file prefix) of a training seed's run: a variant's (``run_recipe.sh`` NAME), or
    the recipe's under the steering decode it trained with."""
    if variant is not None:
        return HERE / variant / f"seed{seed}", "eval"
    if decode == "expected":
        return HERE / "expected" / f"seed{seed}", "eval"
    return (HERE / "A", "test") if seed == 0 else (HERE / f"seed{seed}", "eval")


def seed_run(seed: int, checkpoint: str, decode: str = "argmax", variant: str | None = None) -> report.RunData:
    folder, prefix = seed_folder(seed, decode, variant)
    palettes = {}
    for palette in TEST_PALETTES:
        path = folder / f"{prefix}_{checkpoint}_{palette}.json"
        if path.is_file():
            palettes[palette] = json.loads(path.read_text())
    return dataclasses.replace(report.load_run(folder), evaluation={"palettes": palettes})


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", type=int, nargs="*", default=[0, 1])
    parser.add_argument("--decode", choices=("argmax", "expected"), default="argmax",
                        help="the runs trained with this steering decode")  # fmt: skip
    parser.add_argument("--variant", default=None, help="a variant's folder under docs/results/robust/ instead")
    args = parser.parse_args()
    for checkpoint in ("best", "last"):
        what = args.variant or f"{args.decode} steering"
        print(f"### {checkpoint}.ckpt, training seeds {', '.join(map(str, args.seeds))} ({what})\n")
        runs = [seed_run(seed, checkpoint, args.decode, args.variant) for seed in args.seeds]
        if not all(run.evaluation["palettes"] for run in runs):  # run_recipe.sh LAST=0 tests best.ckpt only
            print(f"(no {checkpoint}.ckpt test files for every seed)\n")
            continue
        print("\n".join(report.table_3(runs)[2:]))
