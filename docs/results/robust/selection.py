"""Which round each selection rule keeps, and how that round drives on the development tracks.

For runs fitted with ``--dagger.keep_rounds`` whose rounds were each driven on the development
seeds (``dev60_round{R}_normal.json``, and ``dev60_avg456_normal.json`` for rounds 4-6's weights
averaged by ``average_rounds.py``), this prints one row per rule (docs/results/robust.md,
"Session of 2026-12-23 22:17 UTC", defines them): the round it keeps per training seed, the mean
of the per-seed means on the development tracks, the episodes under 700 and the laps. A seed
whose kept round was not driven shows "-" and counts for nothing in that row. ``--needed``
prints the rounds that some rule keeps (the ones to drive).

    python docs/results/robust/selection.py quickstart-keep-rounds 0 5 6
    python docs/results/robust/selection.py quickstart-keep-rounds 5 --needed
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dagger_lightning.dagger.callback import replaces_best

HERE = Path(__file__).parent
FLOOR = 700.0


def _latest_within(scores: dict[int, float], margin: float) -> int:
    """The round that ``--dagger.selection_margin`` keeps: the callback's own rule, the rounds in order."""
    best, kept = -np.inf, None
    for r, score in sorted(scores.items()):
        if replaces_best(score, best, margin):
            best, kept = max(score, best), r
    return kept


def picks(run: Path, rounds: list[int]) -> dict[str, int | str]:
    """Each rule's pick from the fit's own validation (avg456: rounds 4-6's averaged weights)."""
    history = {int(r["round"]): r for r in json.loads((run / "history.json").read_text())["rounds"]}
    means = {r: history[r]["return_mean"] for r in rounds}
    return {
        "mean10": _latest_within(means, 0.0),
        "last": max(rounds),
        "margin2": _latest_within(means, 2.0),
        "margin5": _latest_within(means, 5.0),
        "worst10": max(rounds, key=lambda r: (history[r]["return_min"], means[r])),
        "avg456": "avg456",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", help="the runs' folder under docs/results/robust/")
    parser.add_argument("seeds", nargs="+", type=int)
    parser.add_argument("--rounds", default="3-6", help="the validated rounds (default 3-6)")
    parser.add_argument("--needed", action="store_true", help="print the rounds the rules keep, one seed's, and stop")
    args = parser.parse_args()
    low, high = (int(x) for x in args.rounds.split("-"))
    rounds = list(range(low, high + 1))
    folders = [HERE / args.name / f"seed{s}" for s in args.seeds]
    runs = {run: picks(run, rounds) for run in folders}  # each seed's history read once
    if args.needed:
        kept = {pick for chosen in runs.values() for pick in chosen.values() if isinstance(pick, int)}
        print(" ".join(str(r) for r in sorted(kept)))
        return
    rules = ["mean10", "last", "margin2", "margin5", "worst10", "avg456"]
    print("| rule | kept round per seed | mean of the seed means | under 700 | laps |")
    print("|---|---|---|---|---|")
    for rule in rules:
        seed_means, under, laps, episodes, kept = [], 0, 0, 0, []
        for run, chosen in runs.items():
            pick = chosen[rule]
            path = run / f"dev60_{pick if isinstance(pick, str) else f'round{pick}'}_normal.json"
            if not path.exists():
                kept.append("-")
                continue
            found = json.loads(path.read_text())["episodes"]
            returns = [e["return"] for e in found]
            kept.append(str(pick).removeprefix("avg"))
            seed_means.append(float(np.mean(returns)))
            under += sum(r < FLOOR for r in returns)
            episodes += len(returns)
            laps += sum(e["lap_finished"] for e in found)
        if not seed_means:
            continue
        spread = f" ± {np.std(seed_means, ddof=1):.1f}" if len(seed_means) > 1 else ""
        mean = f"{np.mean(seed_means):.1f}{spread}"
        print(f"| {rule} | {', '.join(kept)} | {mean} | {under} of {episodes} | {laps}/{episodes} |")


if __name__ == "__main__":
    main()
