"""The robust-learners table: one row per run of ``run_recipe.sh``, from the committed files.

    python docs/results/robust/ablations.py collect-decoupled/0 mixture-only/0 jitter-only/0
    python docs/results/robust/ablations.py quickstart-attention/0,1,2   # one row over three seeds
    python docs/results/robust/ablations.py netrand-only-seeded/0+quickstart-feedforward/1,2
    python docs/results/robust/ablations.py A/0,1,2 B/0,1,2 --difference   # and the row A - B
    python docs/results/robust/ablations.py A/1,2 B/1,2 --difference --dev # development seeds

Each cell is best.ckpt on the test seeds (40 episodes on normal, 20 on the others, from seed
1000): mean ± std (min, laps finished). Beside them, the fit's wall time (``wall_time.txt``),
the labels best.ckpt trained on and the labels the run collected (``history.json``).

A row of several training seeds (``NAME/0,1,2``, or runs joined by ``+`` where one recipe's
seeds sit under two names) holds the mean of the per-seed means ± their std, the lowest
episode and the laps of all seeds; its fit time and labels are the seeds' means. A palette
that one of the seeds lacks is left empty. ``--difference`` (two rows) adds the first's mean
return minus the second's, with a 95% interval from the two-level bootstrap (training seeds,
then their episodes; ``evaluation.intervals.difference``) and, under the table, an exact
permutation test of the per-seed means: the share of the ways to split all the seeds into two
groups of those sizes whose mean difference is at least the observed one (one-sided).
``--dev`` reads the development-seed files instead (``dev_best_PALETTE.json``, 20 episodes from
seed 900000, on the palettes ``run_recipe.sh``'s ``DEV_PALETTES`` drove), the ones recipes are
compared on; ``--dev60`` the 60-track ones (``dev60_best_normal.json``, 60 episodes from seed
900000 on normal), which the selection and class-weights studies decided on. The last column
counts the first palette's episodes under 700 over the row's seeds.
"""

import argparse
import itertools
import json
import re
from pathlib import Path

import numpy as np

from dagger_lightning import report
from dagger_lightning.envs import TEST_PALETTES
from dagger_lightning.evaluation import intervals

HERE = Path(__file__).parent
PALETTES = ("normal", *(p for p in TEST_PALETTES if p != "normal"))
PREFIX = "eval_best_"  # the test seeds' files; --dev: the development seeds'
DEV_PALETTES = ("normal", "random", "lowcontrast")
FLOOR = 700.0  # the quickstart's target: no test episode under it


def cell(path: Path) -> str:
    """An ``evaluate --output`` file's own summary."""
    if not path.is_file():
        return "—"
    e = json.loads(path.read_text())
    episodes = len(e["episodes"])
    return (f"{e['mean_return']:.1f} ± {e['std_return']:.1f} ({e['min_return']:.0f}, "
            f"{round(e['lap_rate'] * episodes)}/{episodes})")  # fmt: skip


def _fit_total(folder: Path) -> int | None:
    """The fit's seconds: the sum of the fit lines (a resumed fit writes one per part)."""
    text = (folder / "wall_time.txt").read_text() if (folder / "wall_time.txt").is_file() else ""
    seconds = [int(s) for s in re.findall(r"^(?:seed \d+ )?fit.*?: (\d+) s$", text, flags=re.M)]
    return sum(seconds) if seconds else None


def _minutes(seconds: float | None) -> str:
    return "—" if seconds is None else f"{int(seconds) // 60}m{int(seconds) % 60:02d}s"


def folders(run: str) -> list[Path]:
    """The seed folders a row argument names: ``NAME/SEED``, ``NAME/0,1,2``, joined by ``+``."""
    out = []
    for part in run.split("+"):
        name, _, seeds = part.partition("/")
        out += [HERE / name / f"seed{seed}" for seed in seeds.split(",")]
    missing = [str(f) for f in out if not (f / "history.json").is_file()]
    if missing:
        raise SystemExit(
            f"{run!r}: no run_recipe.sh results in {', '.join(missing)}; give NAME/SEED of one under {HERE}."
        )
    return out


def labels(folder: Path) -> tuple[int, int]:
    """(labels best.ckpt trained on, labels collected)."""
    run_data = report.load_run(folder)
    return report.best_checkpoint_labels(run_data), report.labels_of(run_data)


def pooled_cell(paths: list[Path]) -> str:
    """Several seeds' files: the mean of their means ± the std of the means (min, laps)."""
    if not all(p.is_file() for p in paths):
        return "—"
    runs = [json.loads(p.read_text()) for p in paths]
    means = np.array([r["mean_return"] for r in runs])
    episodes = [e for r in runs for e in r["episodes"]]
    laps = sum(e["lap_finished"] for e in episodes)
    return (f"{means.mean():.1f} ± {means.std(ddof=1):.1f} ({min(r['min_return'] for r in runs):.0f}, "
            f"{laps}/{len(episodes)})")  # fmt: skip


def _tested(run: str, palette: str) -> list[dict] | None:
    """Every seed's best.ckpt test file of the palette, read; None where one of them is missing."""
    paths = [f / f"{PREFIX}{palette}.json" for f in folders(run)]
    return [json.loads(path.read_text()) for path in paths] if all(path.is_file() for path in paths) else None


def difference_row(first: str, second: str) -> list[str]:
    """Per palette, the first row's mean return minus the second's, over their seeds' episodes."""
    cells = []
    for p in PALETTES:
        x, y = _tested(first, p), _tested(second, p)
        if x is None or y is None:
            cells.append("—")
            continue
        x, y = ([[e["return"] for e in seed["episodes"]] for seed in tested] for tested in (x, y))
        cells.append(str(intervals.difference(x, y)))
    return [f"{first} - {second}", *cells, "", "", ""]


def permutation_p(first: str, second: str, palette: str) -> float | None:
    """One-sided exact permutation p of the first row's per-seed mean return exceeding the second's."""
    x, y = _tested(first, palette), _tested(second, palette)
    if x is None or y is None:
        return None
    means = np.array([seed["mean_return"] for seed in x + y])
    observed = means[: len(x)].mean() - means[len(x) :].mean()
    splits = [list(c) for c in itertools.combinations(range(len(means)), len(x))]
    diffs = [means[c].mean() - np.delete(means, c).mean() for c in splits]
    return float(np.mean([d >= observed - 1e-9 for d in diffs]))


def row(run: str) -> list[str]:
    seeds = folders(run)
    counted = np.array([labels(f) for f in seeds]).mean(axis=0).round().astype(int)
    if len(seeds) == 1:
        cells = [cell(seeds[0] / f"{PREFIX}{p}.json") for p in PALETTES]
        fit = _minutes(_fit_total(seeds[0]))
    else:
        cells = [pooled_cell([f / f"{PREFIX}{p}.json" for f in seeds]) for p in PALETTES]
        seconds = [_fit_total(f) for f in seeds]
        fit = "—" if None in seconds else f"{_minutes(np.mean(seconds))} (mean)"
    by_name: dict[str, list[str]] = {}
    for f in seeds:
        by_name.setdefault(f.parent.name, []).append(f.name[4:])
    title = " + ".join(f"{name} (seed{'s' * (len(s) > 1)} {', '.join(s)})" for name, s in by_name.items())
    tested = _tested(run, PALETTES[0])
    under = "—" if tested is None else str(sum(e["return"] < FLOOR for seed in tested for e in seed["episodes"]))
    return [title, *cells, fit, f"{counted[0]:,} / {counted[1]:,}", under]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs",
        nargs="+",
        help="NAME/SEED (docs/results/robust/NAME/seedSEED), NAME/0,1,2 or A/0+B/1,2 for one row over seeds",
    )
    parser.add_argument("--difference", action="store_true", help="with two rows: add the first minus the second")
    parser.add_argument("--dev", action="store_true", help="the development seeds' files (normal, random, lowcontrast)")
    parser.add_argument("--dev60", action="store_true", help="the 60 development tracks' files (normal)")
    parser.add_argument("--palettes", nargs="+", help="these palettes' columns instead (--dev --palettes normal green)")
    args = parser.parse_args()
    if args.dev:
        PREFIX, PALETTES = "dev_best_", DEV_PALETTES
    if args.dev60:
        PREFIX, PALETTES = "dev60_best_", ("normal",)
    if args.palettes:
        PALETTES = tuple(args.palettes)
    if args.difference and len(args.runs) != 2:
        parser.error(f"--difference compares two rows; got {len(args.runs)}: {' '.join(args.runs)}.")
    rows = [row(r) for r in args.runs] + ([difference_row(*args.runs)] if args.difference else [])
    header = ["run", *PALETTES, "fit", "labels (best.ckpt / collected)", f"{PALETTES[0]} under {FLOOR:.0f}"]
    print("\n".join(report._table(header, rows)))
    if args.difference:
        tests = {p: permutation_p(*args.runs, p) for p in PALETTES}
        print(
            "\nexact permutation p, per-seed means (one-sided, first above second): "
            + ", ".join(f"{p} {v:.2f}" for p, v in tests.items() if v is not None)
        )
