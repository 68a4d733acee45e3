"""``python -m dagger_lightning export RUN_DIR --dataset-id NAMESPACE/NAME-v0``: a run's aggregate as a Minari dataset.

The dataset goes to Minari's dataset folder (``MINARI_DATASETS_PATH``, default
``~/.minari/datasets``); ``minari.load_dataset(ID)`` reads it back, and
``fit --data.minari_dataset ID`` trains from it. The format is described in
``dagger_lightning/data/minari_io.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning export",
        description="Write a run's DAgger aggregate as a Minari dataset (lossless frames, the expert's actions, "
        "rewards, and learner_acted/step/round per step). Needs the extra: pip install -e '.[minari]'.",
    )
    parser.add_argument("run", type=Path, help="a run folder that `fit` wrote (its data/ is exported)")
    parser.add_argument(
        "--dataset-id",
        "--dataset_id",
        required=True,
        dest="dataset_id",
        help="the Minari id to write, NAMESPACE/NAME-vN (e.g. dagger_lightning/quickstart-v0)",
    )
    parser.add_argument("--force", action="store_true", help="replace an existing local dataset of that id")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    from dagger_lightning.data.minari_io import export_run, load_checked

    try:
        start = time.perf_counter()
        summary = export_run(args.run, args.dataset_id, force=args.force, progress=not args.no_progress)
        written = time.perf_counter() - start
        start = time.perf_counter()
        dataset = load_checked(args.dataset_id)
        steps = sum(len(e) for e in dataset.iterate_episodes())
        loaded = time.perf_counter() - start
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(
        f"Minari dataset {summary['dataset_id']}: {summary['episodes']} episodes, {summary['steps']} steps, "
        f"{summary['bytes'] / 1e6:.1f} MB at {summary['path']}\n"
        f"written in {written:.1f} s; minari.load_dataset and every episode read back in {loaded:.1f} s "
        f"({steps} steps)."
    )
    return 0
