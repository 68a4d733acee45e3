"""``python -m dagger_lightning sweep``: the paper's experiments as one command.

Runs the four architectures x {no regularisation, weight decay, dropout} and
behaviour cloning at DAgger's label budget, evaluates every unregularised run
and BC on all palettes (every run with ``--evaluate_regularised``), then writes the report::

    python -m dagger_lightning sweep --quick --output runs/paper-quick   # ~1 h on 2 CPU cores
    python -m dagger_lightning sweep --output runs/paper                 # the paper's protocol, for a GPU
    python -m dagger_lightning sweep --quick --seeds 0 1 2 --output runs/paper-quick  # 3 training seeds
    python -m dagger_lightning sweep --quick --model.lr 3e-4 --output runs/lr   # any fit flag goes to every run

Every run is a ``fit`` subprocess in ``OUTPUT/<architecture>-<regularisation>``,
or ``OUTPUT/seed<K>/<architecture>-<regularisation>`` with ``--seeds``; the
report pools a setting's runs over the seeds.
Running the sweep again continues it: finished runs are skipped, interrupted
ones resume from their ``last.ckpt``, finished evaluations are kept. A failed
run is reported and the others go on; the report marks what is missing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from dagger_lightning.envs import MAX_EPISODE_STEPS
from dagger_lightning.report import write_report
from dagger_lightning.runfolder import (
    BEST_CHECKPOINT,
    CHECKPOINT_DIRNAME,
    EVALUATION_FILE,
    HISTORY_FILE,
    LAST_CHECKPOINT,
    RunLock,
    RunLockedError,
    atomic_write_bytes,
)
from dagger_lightning.seeds import TEST_BASE

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
ARCHITECTURES = ("feedforward", "recurrent", "attention", "recurrent_attention")
REGULARISATIONS = {"none": None, "weight_decay": "paper/weight_decay.yaml", "dropout": "paper/dropout.yaml"}
BC_RUN = "feedforward-none-bc"
# Test episodes per palette and run: enough for an interval in --quick, the field's 100 in full.
EPISODES = {"quick": 20, "full": 100}


@dataclass
class Run:
    """One ``fit`` of the sweep.

    Attributes:
        name: folder name under the sweep's output (``seed<K>/...`` with several seeds).
        configs: config files, applied in order.
        flags: extra command-line flags.
        evaluate: evaluate its best checkpoint on every palette.
    """

    name: str
    configs: list[Path]
    flags: list[str] = field(default_factory=list)
    evaluate: bool = False


def plan(
    quick: bool,
    architectures: tuple[str, ...] = ARCHITECTURES,
    seeds: tuple[int, ...] | None = None,
    evaluate_regularised: bool = False,
) -> list[Run]:
    """The sweep's runs, in the order they run: every setting, then the next seed's. The
    unregularised runs and BC are evaluated, and with ``evaluate_regularised`` every run."""
    if seeds is not None:
        runs = []
        for seed in seeds:
            for run in plan(quick, architectures, evaluate_regularised=evaluate_regularised):
                run.name = f"seed{seed}/{run.name}"
                run.flags = [*run.flags, "--dagger.seed", str(seed)]
                runs.append(run)
        return runs
    base = CONFIGS / "paper" / ("quick.yaml" if quick else "protocol.yaml")
    runs = []
    for architecture in architectures:
        for regularisation, overlay in REGULARISATIONS.items():
            configs = [base, CONFIGS / "models" / f"{architecture}.yaml"]
            if overlay:
                configs.append(CONFIGS / overlay)
            evaluate = regularisation == "none" or evaluate_regularised
            runs.append(Run(f"{architecture}-{regularisation}", configs, evaluate=evaluate))
    if "feedforward" in architectures:
        # beta = 1 in every round: the same rounds, episodes and labels as DAgger, all driven by the expert.
        bc = Run(BC_RUN, [base, CONFIGS / "models" / "feedforward.yaml"], evaluate=True)
        bc.flags = ["--dagger.beta", "constant", "--dagger.beta_value", "1.0"]
        runs.append(bc)
    return runs


WALL_TIME_FILE = "wall_time.json"


def _add_wall_time(output: Path, seconds: float) -> float:
    """Add this invocation's seconds to the sweep's total (a sweep may span sessions); the total."""
    path = output / WALL_TIME_FILE
    total = (json.loads(path.read_text())["seconds"] if path.is_file() else 0.0) + seconds
    data = json.dumps({"seconds": round(total, 1)}).encode()
    atomic_write_bytes(path, lambda f: f.write(data))
    return total


def fit_finished(folder: Path) -> bool:
    """Whether the run folder holds a finished fit (its history says so)."""
    path = folder / HISTORY_FILE
    return path.is_file() and json.loads(path.read_text()).get("finished", False)


def fit_command(configs: list, flags: list[str], folder: Path) -> list[str]:
    """``fit`` of the configs with the flags into ``folder``, resumed from its last.ckpt if it has one."""
    command = [sys.executable, "-m", "dagger_lightning", "fit"]
    for config in configs:
        command += ["--config", str(config)]
    command += [*flags, "--trainer.default_root_dir", str(folder)]
    if (folder / CHECKPOINT_DIRNAME / LAST_CHECKPOINT).is_file():
        command += ["--ckpt_path", "last"]
    return command


def _fit_command(run: Run, folder: Path, extra: list[str]) -> list[str]:
    return fit_command(run.configs, [*extra, *run.flags, "--trainer.logger.init_args.name", run.name.replace("/", "-")],
                       folder)  # fmt: skip


def _evaluate_command(folder: Path, episodes: int, max_episode_steps: int) -> list[str]:
    return [
        sys.executable, "-m", "dagger_lightning", "evaluate",
        "--ckpt_path", str(folder / CHECKPOINT_DIRNAME / BEST_CHECKPOINT),
        "--palette", "all", "--episodes", str(episodes), "--seed", str(TEST_BASE),
        "--max_episode_steps", str(max_episode_steps), "--output", str(folder / EVALUATION_FILE), "--no_progress",
    ]  # fmt: skip


def run_logged(command: list[str], log: Path) -> bool:
    """Run ``command`` with its output appended to ``log``; whether it succeeded."""
    with open(log, "a") as f:
        f.write(f"$ {' '.join(command)}\n")
        f.flush()
        return subprocess.run(command, stdout=f, stderr=subprocess.STDOUT).returncode == 0


def sweep(
    output: Path,
    quick: bool,
    architectures: tuple[str, ...] = ARCHITECTURES,
    episodes: int = EPISODES["quick"],
    max_episode_steps: int = MAX_EPISODE_STEPS,
    fit_flags: list[str] | None = None,
    dry_run: bool = False,
    seeds: tuple[int, ...] | None = None,
    evaluate_regularised: bool = False,
) -> int:
    """Run (or continue) the sweep in ``output``, then write the report; returns the exit status.

    One sweep at a time writes ``output`` (a second is refused at once); each run's
    ``fit`` locks its own folder.
    """
    output.mkdir(parents=True, exist_ok=True)
    with RunLock(output):
        runs = plan(quick, architectures, seeds, evaluate_regularised)
        return _sweep(output, runs, episodes, max_episode_steps, fit_flags, dry_run)


def _sweep(output, runs, episodes, max_episode_steps, fit_flags, dry_run) -> int:
    failed = []
    for i, run in enumerate(runs, 1):
        folder = output / run.name
        steps = []
        if not fit_finished(folder):
            steps.append(("fit", _fit_command(run, folder, fit_flags or [])))
        if run.evaluate and not (folder / EVALUATION_FILE).is_file():
            steps.append(("evaluate", _evaluate_command(folder, episodes, max_episode_steps)))
        for kind, command in steps:
            if dry_run:
                print(" ".join(command))
                continue
            folder.mkdir(parents=True, exist_ok=True)
            start = time.perf_counter()
            print(f"[{i}/{len(runs)}] {run.name}: {kind} ...", flush=True)
            ok = run_logged(command, folder / "sweep.log")
            elapsed = time.perf_counter() - start
            _add_wall_time(output, elapsed)  # after every step: a sweep stopped mid-way keeps its time
            print(f"[{i}/{len(runs)}] {run.name}: {kind} {'done' if ok else 'FAILED'} "
                  f"in {elapsed:.0f} s (log: {folder / 'sweep.log'})", flush=True)  # fmt: skip
            if not ok:
                failed.append(f"{run.name} ({kind})")
                break
    if dry_run:
        return 0
    wall = _add_wall_time(output, 0.0)
    print(f"Sweep wall time so far: {wall / 60:.1f} min over all its invocations ({output / WALL_TIME_FILE}).")
    folders = [output / run.name for run in runs if (output / run.name / HISTORY_FILE).is_file()]
    report = write_report(folders, output / "report")
    print(f"Report: {report}")
    if failed:
        print(f"error: {len(failed)} step(s) failed: {', '.join(failed)}; run the sweep again to retry them.",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning sweep",
        description="The paper's experiments: 4 architectures x {none, weight decay, dropout} and DAgger vs BC, "
        "each evaluated on every palette, then `report`. Run it again to continue an interrupted sweep.",
    )
    parser.add_argument("--output", default=None, help="sweep folder (default runs/paper or runs/paper-quick)")
    parser.add_argument("--quick", action="store_true", help="configs/paper/quick.yaml: about 1 h on 2 CPU cores")
    parser.add_argument("--architectures", nargs="+", default=list(ARCHITECTURES), choices=ARCHITECTURES,
                        help="architectures to run (default: all four)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=None,
                        help=f"test episodes per palette (default {EPISODES['quick']} with --quick, "
                        f"{EPISODES['full']} without)")  # fmt: skip
    parser.add_argument("--max_episode_steps", type=int, default=MAX_EPISODE_STEPS,
                        help="step cap of the test episodes (default: CarRacing's 1000)")  # fmt: skip
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="training seeds: every setting once per seed, in OUTPUT/seed<K>/ (default: one run "
                        "per setting, the config's seed)")  # fmt: skip
    parser.add_argument("--evaluate_regularised", action="store_true",
                        help="also evaluate the weight-decay and dropout runs on every palette, so Table 3 tests "
                        "regularisation on test seeds (default: only the unregularised runs and BC)")  # fmt: skip
    parser.add_argument("--dry_run", "--dry-run", action="store_true", help="print the commands without running them")
    parser.epilog = "Any other flag (e.g. --dagger.seed 1) is passed to every run's `fit`."
    args, fit_flags = parser.parse_known_args(argv)
    if any(not flag.startswith("--") for flag in fit_flags[:1]):
        print(f"error: unexpected argument {fit_flags[0]!r}; fit flags start with --.", file=sys.stderr)
        return 2
    episodes = args.episodes if args.episodes is not None else EPISODES["quick" if args.quick else "full"]
    if episodes < 1:
        print(f"error: --episodes must be at least 1, got {episodes}.", file=sys.stderr)
        return 2
    output = Path(args.output or ("runs/paper-quick" if args.quick else "runs/paper"))
    if output.exists() and not output.is_dir():
        print(f"error: --output {str(output)!r} is a file; pass a folder.", file=sys.stderr)
        return 2
    try:
        return sweep(
            output, args.quick, tuple(args.architectures), episodes, args.max_episode_steps, fit_flags, args.dry_run,
            tuple(args.seeds) if args.seeds else None, args.evaluate_regularised,
        )  # fmt: skip
    except RunLockedError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
