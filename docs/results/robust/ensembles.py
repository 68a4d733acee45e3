"""Ensembles of ``run_recipe.sh``'s runs (``run_ensemble.sh``) against their members, on the
same test tracks (40 normal-colour seeds from 1000, 20 on the other palettes).

    python docs/results/robust/ensembles.py quickstart-feedforward 0 1 2

Seeds: one row per member's best.ckpt, the mean of the members' means ± their std (the
figure a single run of the recipe is expected to give), the ensemble of their best.ckpt
(``NAME/ensemble-seeds0-1-2``), and per palette the ensemble's return minus the members'
mean return on the same track, with its bootstrap 95% interval over the tracks.

Rounds: per seed that has one, the ensemble of the run's validated rounds
(``NAME/seedS/eval_rounds_P.json``) beside best.ckpt and last.ckpt (best.ckpt's episodes
where it holds the last round, whose weights last.ckpt holds too), and the per-track
differences pooled over the seeds (two-level bootstrap: seeds drawn, then their tracks;
``dagger_lightning.evaluation.intervals``).

    python docs/results/robust/ensembles.py robust-keep-rounds 1 2 --dev

``--dev``: the development seeds instead (``run_rounds_dev.sh``): per seed best.ckpt and each
span of rounds driven as one (``dev_rounds{FIRST}-{LAST}_PALETTE.json``), and per span its
difference from best.ckpt track by track, pooled over the seeds as above.
"""

import argparse
import json
import re
from pathlib import Path

import numpy as np
from ablations import DEV_PALETTES, PALETTES, cell, pooled_cell

from dagger_lightning import report
from dagger_lightning.evaluation import intervals

HERE = Path(__file__).parent


def returns(path: Path) -> dict[int, float] | None:
    """An ``evaluate --output`` file's returns by test seed, or None where it is missing."""
    if not path.is_file():
        return None
    return {e["seed"]: e["return"] for e in json.loads(path.read_text())["episodes"]}


def _paired(x: dict[int, float], ys: list[dict[int, float]]) -> list[float]:
    """x minus the mean of ys, track by track (the same test seeds)."""
    if any(y.keys() != x.keys() for y in ys):
        raise SystemExit("An ensemble and its members were tested on different seeds; rerun one of them.")
    return [x[s] - np.mean([y[s] for y in ys]) for s in sorted(x)]


def seed_table(name: str, seeds: list[str]) -> list[str]:
    members = [HERE / name / f"seed{s}" for s in seeds]
    ensemble = HERE / name / f"ensemble-seeds{'-'.join(seeds)}"
    rows = [
        [f"seed {s}: best.ckpt", *(cell(m / f"eval_best_{p}.json") for p in PALETTES)] for s, m in zip(seeds, members)
    ]
    rows.append(["mean of the seeds", *(pooled_cell([m / f"eval_best_{p}.json" for m in members]) for p in PALETTES)])
    rows.append([f"ensemble of the {len(seeds)}", *(cell(ensemble / f"eval_{p}.json") for p in PALETTES)])
    deltas = []
    for p in PALETTES:
        x, ys = returns(ensemble / f"eval_{p}.json"), [returns(m / f"eval_best_{p}.json") for m in members]
        deltas.append("—" if x is None or None in ys else f"{intervals.interval([_paired(x, ys)])}")
    rows.append(["ensemble - the seeds' mean, per track", *deltas])
    return report._table(["", *PALETTES], rows)


def rounds_table(name: str, seeds: list[str]) -> list[str]:
    rows, against_best, against_last = [], {p: [] for p in PALETTES}, []
    for s in seeds:
        folder = HERE / name / f"seed{s}"
        ensemble = {p: returns(folder / f"eval_rounds_{p}.json") for p in PALETTES}
        if ensemble["normal"] is None:
            continue
        run = report.load_run(folder)
        validated = [int(h["round"]) for h in run.history["rounds"] if "return_mean" in h]
        chosen = int(report.best_checkpoint_record(run)["round"])
        last = folder / ("eval_best_normal.json" if chosen == validated[-1] else "eval_last_normal.json")
        # (best.ckpt holding the last round has last.ckpt's weights, so its episodes are last.ckpt's)
        for p in PALETTES:
            best = returns(folder / f"eval_best_{p}.json")
            if ensemble[p] is not None and best is not None:
                against_best[p].append(_paired(ensemble[p], [best]))
        last_returns = returns(last)
        if last_returns is not None:
            against_last.append(_paired(ensemble["normal"], [last_returns]))
        rows += [
            [f"seed {s}: best.ckpt (round {chosen})", *(cell(folder / f"eval_best_{p}.json") for p in PALETTES)],
            [f"seed {s}: last.ckpt (round {validated[-1]})", cell(last), *("—" for _ in PALETTES[1:])],
            [f"seed {s}: rounds {validated[0]}-{validated[-1]}", *(cell(folder / f"eval_rounds_{p}.json")
                                                                   for p in PALETTES)],
        ]  # fmt: skip
    if not rows:
        return []
    pooled = [f"{intervals.interval(runs)} ({len(runs)})" if runs else "—" for runs in against_best.values()]
    lines = report._table(["", *PALETTES], [*rows, ["rounds - best.ckpt, per track (seeds)", *pooled]])
    if against_last:
        lines.append(f"\nrounds ensemble - last.ckpt on normal, over {len(against_last)} seeds: "
                     f"{intervals.interval(against_last)}")  # fmt: skip
    return lines


def dev_rounds_table(name: str, seeds: list[str]) -> list[str]:
    """``run_rounds_dev.sh``'s files: best.ckpt and each span of rounds, on the development seeds."""
    rows, differences = [], {}
    for s in seeds:
        folder = HERE / name / f"seed{s}"
        chosen = int(report.best_checkpoint_record(report.load_run(folder))["round"])
        rows.append(
            [f"seed {s}: best.ckpt (round {chosen})", *(cell(folder / f"dev_best_{p}.json") for p in DEV_PALETTES)]
        )
        spans = sorted({m.group(1) for f in folder.glob("dev_rounds*_*.json")
                        if (m := re.match(r"dev_rounds(\d+-\d+)_", f.name))})  # fmt: skip
        for span in spans:
            rows.append(
                [f"seed {s}: rounds {span}", *(cell(folder / f"dev_rounds{span}_{p}.json") for p in DEV_PALETTES)]
            )
            for p in DEV_PALETTES:
                x, best = returns(folder / f"dev_rounds{span}_{p}.json"), returns(folder / f"dev_best_{p}.json")
                if x is not None and best is not None:
                    differences.setdefault(span, {q: [] for q in DEV_PALETTES})[p].append(_paired(x, [best]))
    for span, by_palette in sorted(differences.items()):
        cells = [f"{intervals.interval(runs)} ({len(runs)})" if runs else "—" for runs in by_palette.values()]
        rows.append([f"rounds {span} - best.ckpt, per track (seeds)", *cells])
    return report._table(["development seeds", *DEV_PALETTES], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", help="the run_recipe.sh NAME (docs/results/robust/NAME)")
    parser.add_argument("seeds", nargs="+", help="the training seeds the ensemble joined")
    parser.add_argument("--dev", action="store_true", help="run_rounds_dev.sh's development-seed files instead")
    args = parser.parse_args()
    if args.dev:
        print("\n".join(dev_rounds_table(args.name, args.seeds)))
        return
    print("\n".join(seed_table(args.name, args.seeds)))
    lines = rounds_table(args.name, args.seeds)
    if lines:
        print("\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
