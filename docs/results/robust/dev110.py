"""Per-seed rows over the 110 development tracks (900000-900109) of ``run_recipe.sh`` runs, and each arm's total.

    python docs/results/robust/dev110.py quickstart-lr3e-4 quickstart-cosine quickstart-lr1.5e-4 --seeds 23-30
    python docs/results/robust/dev110.py quickstart-lr3e-4 quickstart-val30:rounds4-6 --seeds 23-30 --difference

A run's 110 tracks are its ``dev60_best_normal.json`` (60 episodes from seed 900000) and
``dev_best_normal_900060.json`` (50 from 900060); an arm written ``NAME:POLICY`` reads the same run's
``dev60_POLICY_normal.json`` and ``dev_POLICY_normal_900060.json`` instead (e.g. ``rounds4-6``: its rounds 4-6
driven as one, ``evaluate --ckpt_path`` over their ``round*.ckpt``). Each row gives, per arm, the validated
rounds and the round best.ckpt holds (``history.json``), then the 110 episodes' mean ± std (min, laps) and the
count under 700. Under the table: per arm, the mean ± std (ddof 1) of the seed means, episodes under 700, laps
and stalls of 50+ steps, and with ``--difference`` the first arm minus each other, with the two-level bootstrap
interval (``evaluation.intervals.difference``). Seeds an arm lacks are left empty and out of its totals.
"""

import argparse
import json
from pathlib import Path

import numpy as np
from ablations import FLOOR, HERE

from dagger_lightning.evaluation import intervals


def files(policy: str) -> tuple[str, str]:
    """The two evaluation files of one policy of a run: 60 tracks from 900000, 50 from 900060."""
    return f"dev60_{policy}_normal.json", f"dev_{policy}_normal_900060.json"


def folder(arm: str, seed: int) -> Path:
    """The seed's folder of an arm's run (``NAME`` or ``NAME:POLICY``)."""
    return HERE / arm.partition(":")[0] / f"seed{seed}"


def episodes(arm: str, seed: int) -> list[dict] | None:
    names = files(arm.partition(":")[2] or "best")
    found_in = folder(arm, seed)
    if not all((found_in / name).is_file() for name in names):
        return None
    found = [e for name in names for e in json.loads((found_in / name).read_text())["episodes"]]
    assert sorted(e["seed"] for e in found) == list(range(900000, 900110)), f"{found_in}: not the 110 tracks"
    return found


def seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("arms", nargs="+", help="run names under docs/results/robust/")
    parser.add_argument("--seeds", type=seeds, required=True, help="training seeds, e.g. 23-30")
    parser.add_argument("--difference", action="store_true", help="the first arm minus each other one")
    args = parser.parse_args()
    returns = {arm: {} for arm in args.arms}
    for seed in args.seeds:
        cells = [str(seed)]
        for arm in args.arms:
            found = episodes(arm, seed)
            if found is None:
                cells += ["", ""]
                continue
            rounds = [r for r in json.loads((folder(arm, seed) / "history.json").read_text())["rounds"]
                      if "return_mean" in r]  # fmt: skip
            returns[arm][seed] = found
            values = np.array([e["return"] for e in found])
            laps = sum(e["lap_finished"] for e in found)
            validated = " / ".join(f"{r['return_mean']:.1f}" for r in rounds)
            cells.append(f"{validated}, r{int(rounds[-1]['selected_round'])}")
            cells.append(f"{values.mean():.1f} ± {values.std():.1f} ({values.min():.0f}, {laps}/110), "
                         f"{int((values < FLOOR).sum())}")  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    for arm, runs in returns.items():
        if not runs:
            continue
        means = np.array([np.mean([e["return"] for e in eps]) for eps in runs.values()])
        found = [e for eps in runs.values() for e in eps]
        under = sum(e["return"] < FLOOR for e in found)
        stalls = sum(e.get("stalled_steps", 0) >= 50 for e in found)
        laps = sum(e["lap_finished"] for e in found)
        spread = means.std(ddof=1) if len(means) > 1 else 0.0
        print(f"{arm}: seeds {sorted(runs)}, {means.mean():.1f} ± {spread:.1f}, {under} of {len(found)} under 700, "
              f"{laps}/{len(found)} laps, {stalls} stalls of 50+ steps")  # fmt: skip
    if args.difference:
        first = returns[args.arms[0]]
        for arm in args.arms[1:]:
            shared = sorted(set(first) & set(returns[arm]))
            x, y = ([[e["return"] for e in runs[s]] for s in shared] for runs in (first, returns[arm]))
            diff = intervals.difference(x, y)
            print(f"{args.arms[0]} - {arm} on seeds {shared}: {diff}")


if __name__ == "__main__":
    main()
