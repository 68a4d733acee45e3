"""best.ckpt against last.ckpt on the same test tracks, for every run of ``run_recipe.sh`` that
evaluated both (``eval_best_normal.json`` and ``eval_last_normal.json``: 40 normal-colour test
seeds from 1000).

    python docs/results/robust/best_vs_last.py                  # every such run
    python docs/results/robust/best_vs_last.py quickstart-      # the runs whose NAME starts so

One row per run: the round best.ckpt holds (of the last round), each checkpoint's mean (laps), and the mean of the
per-track differences (best minus last; the two drove the same seeds). The last line pools the
runs: the mean difference with its two-level bootstrap 95% interval (runs drawn, then their
tracks; ``dagger_lightning.evaluation.intervals``), and in how many runs each checkpoint won.
The runs are of different recipes, so the pool answers "does the selection rule pick the
better policy", not "how good is a recipe".
"""

import argparse
import json
from pathlib import Path

import numpy as np

from dagger_lightning import report
from dagger_lightning.evaluation import intervals

HERE = Path(__file__).parent


def _episodes(path: Path) -> dict[int, dict]:
    return {e["seed"]: e for e in json.loads(path.read_text())["episodes"]}


def paired(folder: Path) -> tuple[dict[int, dict], dict[int, dict]] | None:
    """(best, last) episodes by test seed, or None where the run lacks one of them."""
    best, last = folder / "eval_best_normal.json", folder / "eval_last_normal.json"
    if not (best.is_file() and last.is_file()):
        return None
    best_episodes, last_episodes = _episodes(best), _episodes(last)
    if best_episodes.keys() != last_episodes.keys():
        raise SystemExit(f"{folder}: best.ckpt and last.ckpt were tested on different seeds; rerun one of them.")
    return best_episodes, last_episodes


def _summary(episodes: dict[int, dict]) -> str:
    returns = [e["return"] for e in episodes.values()]
    laps = sum(e["lap_finished"] for e in episodes.values())
    return f"{np.mean(returns):.1f} ({laps}/{len(returns)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("prefix", nargs="?", default="", help="only the runs whose NAME starts with this")
    args = parser.parse_args()
    rows, differences, same = [], [], []
    for folder in sorted(HERE.glob(f"{args.prefix}*/seed*")):
        pair = paired(folder)
        if pair is None:
            continue
        best, last = pair
        delta = [best[s]["return"] - last[s]["return"] for s in sorted(best)]
        differences.append(delta)
        run = report.load_run(folder)
        selected, last_round = int(report.best_checkpoint_record(run)["round"]), int(run.history["rounds"][-1]["round"])
        same.append(selected == last_round)
        rows.append([f"{folder.parent.name} (seed {folder.name[4:]})", f"{selected} of {last_round}",
                     _summary(best), _summary(last), f"{np.mean(delta):+.1f}"])  # fmt: skip
    if not differences:
        raise SystemExit(f"No run under {HERE} whose name starts with {args.prefix!r} has both evaluations.")
    header = ["run", "best.ckpt round", "best.ckpt", "last.ckpt", "best - last"]
    print("\n".join(report._table(header, rows)))
    means = [np.mean(d) for d, level in zip(differences, same) if not level]
    won, lost = sum(m > 0 for m in means), sum(m < 0 for m in means)
    print(
        f"\nbest - last over {len(differences)} runs ({sum(map(len, differences))} paired tracks): "
        f"{intervals.interval(differences)}; best.ckpt ahead in {won}, behind in {lost}, "
        f"the same round in {sum(same)}."
    )


if __name__ == "__main__":
    main()
