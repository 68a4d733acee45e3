"""``python -m dagger_lightning sweep``: the paper's experiments as one command.

Runs the four architectures x {no regularisation, weight decay, dropout} and
behaviour cloning at DAgger's label budget, evaluates every unregularised run
and BC on all palettes, then writes the report::

    python -m dagger_lightning sweep --quick --output runs/paper-quick   # ~1 h on 2 CPU cores
    python -m dagger_lightning sweep --output runs/paper                 # the paper's protocol, for a GPU
    python -m dagger_lightning sweep --quick --dagger.seed 1 --output runs/seed1   # any fit flag goes to every run

Every run is a ``fit`` subprocess in ``OUTPUT/<architecture>-<regularisation>``.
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

from dagger_lightning.dagger.callback import CHECKPOINT_DIRNAME, HISTORY_FILE
from dagger_lightning.envs import MAX_EPISODE_STEPS
from dagger_lightning.report import EVALUATION_FILE, write_report
from dagger_lightning.seeds import TEST_BASE

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
ARCHITECTURES = ("feedforward", "recurrent", "attention", "recurrent_attention")
REGULARISATIONS = {"none": None, "weight_decay": "paper/weight_decay.yaml", "dropout": "paper/dropout.yaml"}
BC_RUN = "feedforward-none-bc"
# Test episodes per palette: the paper's evaluation was a handful of laps per track.
EPISODES = {"quick": 3, "full": 20}


@dataclass
class Run:
    """One ``fit`` of the sweep.

    Attributes:
        name: folder name under the sweep's output.
        configs: config files, applied in order.
        flags: extra command-line flags.
        evaluate: evaluate its best checkpoint on every palette.
    """

    name: str
    configs: list[Path]
    flags: list[str] = field(default_factory=list)
    evaluate: bool = False


def plan(quick: bool, architectures: tuple[str, ...] = ARCHITECTURES) -> list[Run]:
    """The sweep's runs, in the order they run."""
    base = CONFIGS / "paper" / ("quick.yaml" if quick else "protocol.yaml")
    runs = []
    for architecture in architectures:
        for regularisation, overlay in REGULARISATIONS.items():
            configs = [base, CONFIGS / "models" / f"{architecture}.yaml"]
            if overlay:
                configs.append(CONFIGS / overlay)
            runs.append(Run(f"{architecture}-{regularisation}", configs, evaluate=regularisation == "none"))
    if "feedforward" in architectures:
        # beta = 1 in every round: the same rounds, episodes and labels as DAgger, all driven by the expert.
        bc = Run(BC_RUN, [base, CONFIGS / "models" / "feedforward.yaml"], evaluate=True)
        bc.flags = ["--dagger.beta", "constant", "--dagger.beta_value", "1.0"]
        runs.append(bc)
    return runs


def _finished(folder: Path) -> bool:
    path = folder / HISTORY_FILE
    return path.is_file() and json.loads(path.read_text()).get("finished", False)


def _fit_command(run: Run, folder: Path, extra: list[str]) -> list[str]:
    command = [sys.executable, "-m", "dagger_lightning", "fit"]
    for config in run.configs:
        command += ["--config", str(config)]
    command += [
        *extra,
        *run.flags,
        "--trainer.default_root_dir",
        str(folder),
        "--trainer.logger.init_args.name",
        run.name,
    ]
    if (folder / CHECKPOINT_DIRNAME / "last.ckpt").is_file():
        command += ["--ckpt_path", "last"]
    return command


def _evaluate_command(folder: Path, episodes: int, max_episode_steps: int) -> list[str]:
    return [
        sys.executable, "-m", "dagger_lightning", "evaluate",
        "--ckpt_path", str(folder / CHECKPOINT_DIRNAME / "best.ckpt"),
        "--palette", "all", "--episodes", str(episodes), "--seed", str(TEST_BASE), "--num_envs", "2",
        "--max_episode_steps", str(max_episode_steps), "--output", str(folder / EVALUATION_FILE), "--no_progress",
    ]  # fmt: skip


def _run(command: list[str], log: Path) -> bool:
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
) -> int:
    """Run (or continue) the sweep in ``output``, then write the report; returns the exit status."""
    output.mkdir(parents=True, exist_ok=True)
    runs = plan(quick, architectures)
    failed = []
    for i, run in enumerate(runs, 1):
        folder = output / run.name
        steps = []
        if not _finished(folder):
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
            ok = _run(command, folder / "sweep.log")
            print(f"[{i}/{len(runs)}] {run.name}: {kind} {'done' if ok else 'FAILED'} "
                  f"in {time.perf_counter() - start:.0f} s (log: {folder / 'sweep.log'})", flush=True)  # fmt: skip
            if not ok:
                failed.append(f"{run.name} ({kind})")
                break
    if dry_run:
        return 0
    report = write_report([output / run.name for run in runs if (output / run.name).is_dir()], output / "report")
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
    parser.add_argument("--dry_run", action="store_true", help="print the commands without running them")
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
    return sweep(
        output, args.quick, tuple(args.architectures), episodes, args.max_episode_steps, fit_flags, args.dry_run
    )
