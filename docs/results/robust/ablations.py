"""The robust-learners table: one row per run of ``run_recipe.sh``, from the committed files.

    python docs/results/robust/ablations.py collect-decoupled/0 mixture-only/0 jitter-only/0

Each cell is best.ckpt on the test seeds (40 episodes on normal, 20 on the others, from seed
1000): mean ± std (min, laps finished). Beside them, the fit's wall time (``wall_time.txt``),
the labels best.ckpt trained on and the labels the run collected (``history.json``).
"""

import argparse
import json
import re
from pathlib import Path

from dagger_lightning import report
from dagger_lightning.envs import PALETTE_NAMES

HERE = Path(__file__).parent
PALETTES = ("normal", *(p for p in PALETTE_NAMES if p != "normal"))


def cell(path: Path) -> str:
    """An ``evaluate --output`` file's own summary."""
    if not path.is_file():
        return "—"
    e = json.loads(path.read_text())
    episodes = len(e["episodes"])
    return (f"{e['mean_return']:.1f} ± {e['std_return']:.1f} ({e['min_return']:.0f}, "
            f"{round(e['lap_rate'] * episodes)}/{episodes})")  # fmt: skip


def fit_seconds(folder: Path) -> str:
    """The fit's wall time: the sum of the fit lines (a resumed fit writes one per part)."""
    text = (folder / "wall_time.txt").read_text() if (folder / "wall_time.txt").is_file() else ""
    seconds = [int(s) for s in re.findall(r"^(?:seed \d+ )?fit.*?: (\d+) s$", text, flags=re.M)]
    return f"{sum(seconds) // 60}m{sum(seconds) % 60:02d}s" if seconds else "—"


def row(run: str) -> list[str]:
    name, seed = run.split("/")
    folder = HERE / name / f"seed{seed}"
    run_data = report.load_run(folder)
    last = run_data.history["rounds"][-1]
    collected = int(last.get("labels_total", last.get("dataset_size", 0)))
    labels = f"{report.best_checkpoint_labels(run_data):,} / {collected:,}"
    return [f"{name} (seed {seed})", *(cell(folder / f"eval_best_{p}.json") for p in PALETTES),
            fit_seconds(folder), labels]  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="NAME/SEED: docs/results/robust/NAME/seedSEED")
    args = parser.parse_args()
    header = ["run", *PALETTES, "fit", "labels (best.ckpt / collected)"]
    print("\n".join(report._table(header, [row(r) for r in args.runs])))
