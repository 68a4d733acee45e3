"""``python -m dagger_lightning ensemble``: one recipe fitted over several training seeds, then
the seeds' best.ckpt driven as one policy on the test seeds (``models/ensemble.py``)::

    python -m dagger_lightning ensemble --config configs/quickstart.yaml --seeds 0 1 2 --output runs/ensemble
    python -m dagger_lightning ensemble --config configs/quickstart.yaml --palette all --model.lr 3e-4

Each seed is a ``fit`` in ``OUTPUT/seed<K>`` with ``--dagger.seed K`` (its log in
``OUTPUT/seed<K>/ensemble.log``; where the configs log to W&B, its run is named ``NAME-seed<K>``
after the configs' run name). Running the command again continues it: finished fits are
kept and interrupted ones resume from their ``last.ckpt``; the evaluation runs again. It lands
in ``OUTPUT/evaluation.json``, in ``evaluate``'s format (``--palette all``: one object per
palette under ``"palettes"``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import yaml

from dagger_lightning.envs import MAX_EPISODE_STEPS, PALETTE_NAMES
from dagger_lightning.runfolder import (
    BEST_CHECKPOINT,
    CHECKPOINT_DIRNAME,
    EVALUATION_FILE,
    HISTORY_FILE,
    RunLock,
    RunLockedError,
)
from dagger_lightning.seeds import TEST_BASE, check_test_seed
from dagger_lightning.sweep import fit_command, fit_finished, run_logged

DEFAULT_SEEDS = (0, 1, 2)


def ensemble(
    output: Path,
    configs: list[str],
    seeds: tuple[int, ...] = DEFAULT_SEEDS,
    fit_flags: list[str] | None = None,
    palette: str = "normal",
    episodes: int = 20,
    test_seed: int = TEST_BASE,
    max_episode_steps: int = MAX_EPISODE_STEPS,
) -> int:
    """Fit (or continue) every seed's run in ``output``, then evaluate their ensemble; the exit status."""
    fit_flags = fit_flags or []
    output.mkdir(parents=True, exist_ok=True)
    with RunLock(output, advice="or pass another --output"):
        for i, k in enumerate(seeds, 1):
            folder = output / f"seed{k}"
            if fit_finished(folder):
                print(f"[{i}/{len(seeds)}] seed {k}: fitted ({folder / HISTORY_FILE})", flush=True)
                continue
            folder.mkdir(parents=True, exist_ok=True)
            log = folder / "ensemble.log"
            start = time.perf_counter()
            print(f"[{i}/{len(seeds)}] seed {k}: fit ... (log: {log})", flush=True)
            flags = [*fit_flags, "--dagger.seed", str(k), *wandb_name_flags(configs, fit_flags, k)]
            if not run_logged(fit_command(configs, flags, folder), log):
                lines = [line for line in log.read_text().splitlines() if line.strip()]
                print(f"error: the fit of seed {k} failed ({lines[-1] if lines else 'no output'}); its log is "
                      f"{log}. Run the command again to resume it once that is fixed.", file=sys.stderr)  # fmt: skip
                return 1
            print(f"[{i}/{len(seeds)}] seed {k}: fitted in {time.perf_counter() - start:.0f} s", flush=True)
        command = [
            sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path",
            *(str(output / f"seed{k}" / CHECKPOINT_DIRNAME / BEST_CHECKPOINT) for k in seeds),
            "--palette", palette, "--episodes", str(episodes), "--seed", str(test_seed),
            "--max_episode_steps", str(max_episode_steps), "--output", str(output / EVALUATION_FILE),
        ]  # fmt: skip
        print(f"The ensemble of {len(seeds)} seeds on {palette}:", flush=True)
        if subprocess.run(command).returncode != 0:
            return 1
    print(f"Evaluation: {output / EVALUATION_FILE}")
    return 0


def wandb_name_flags(configs: list[str], fit_flags: list[str], seed: int) -> list[str]:
    """``--trainer.logger.init_args.name NAME-seed<seed>`` where the configs' last word on
    ``trainer.logger`` is a ``WandbLogger`` (NAME: its run name, else ``ensemble``), so that
    each seed's W&B run has a name of its own; nothing where the flags set the logger themselves."""
    if any(f.split("=")[0].startswith("--trainer.logger") for f in fit_flags):
        return []
    logger = None
    for config in configs:
        trainer = (yaml.safe_load(Path(config).read_text()) or {}).get("trainer") or {}
        logger = trainer.get("logger", logger)
    if not (isinstance(logger, dict) and str(logger.get("class_path", "")).endswith("WandbLogger")):
        return []
    name = (logger.get("init_args") or {}).get("name") or "ensemble"
    return ["--trainer.logger.init_args.name", f"{name}-seed{seed}"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning ensemble",
        allow_abbrev=False,  # --seed is neither --seeds nor --test_seed; it is refused below
        description="Fit one recipe over several training seeds, then evaluate their best.ckpt as one policy "
        "(on the mean of their log-probabilities; PilotNets: of their actions). Run it again to continue.",
    )
    parser.add_argument("--config", action="append", required=True, help="a fit config (repeat to layer several)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS),
                        help="training seeds, one fit each in OUTPUT/seed<K> (default 0 1 2)")  # fmt: skip
    parser.add_argument("--output", default="runs/ensemble", help="the ensemble's folder (default runs/ensemble)")
    parser.add_argument("--palette", default="normal", help=f"test palette: one of {', '.join(PALETTE_NAMES)}, or all")
    parser.add_argument("--episodes", type=int, default=20, help="test episodes per palette (default 20)")
    parser.add_argument("--test_seed", type=int, default=TEST_BASE,
                        help=f"the first test episode's env seed (default {TEST_BASE}; the training seeds are "
                        "--seeds)")  # fmt: skip
    parser.add_argument("--max_episode_steps", type=int, default=MAX_EPISODE_STEPS,
                        help="step cap of the test episodes (default: CarRacing's 1000)")  # fmt: skip
    parser.epilog = "Any other flag (e.g. --model.lr 3e-4) is passed to every seed's `fit`."
    args, fit_flags = parser.parse_known_args(argv)
    problem = None
    if fit_flags and not fit_flags[0].startswith("--"):
        problem = f"unexpected argument {fit_flags[0]!r}; fit flags start with --."
    elif "--seed" in (f.split("=")[0] for f in fit_flags):
        problem = "--seed is ambiguous here: give the training seeds as --seeds and the first test seed as --test_seed."
    elif any(f.split("=")[0] in ("--dagger.seed", "--trainer.default_root_dir", "--ckpt_path") for f in fit_flags):
        problem = (
            "--dagger.seed, --trainer.default_root_dir and --ckpt_path are set per seed; give --seeds and --output "
            "(a seed's unfinished fit resumes from its last.ckpt by itself)."
        )
    elif missing := [c for c in args.config if not Path(c).is_file()]:
        problem = f"--config {missing[0]!r} does not exist; pass a fit config such as configs/quickstart.yaml."
    elif len(args.seeds) < 2 or len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        problem = f"--seeds needs at least 2 distinct seeds >= 0, got {' '.join(map(str, args.seeds))}."
    elif args.palette != "all" and args.palette not in PALETTE_NAMES:
        problem = f"Unknown --palette {args.palette!r}; valid: {', '.join(PALETTE_NAMES)}, or all."
    elif args.episodes < 1 or args.max_episode_steps < 1:
        problem = (
            f"--episodes and --max_episode_steps must be at least 1, got {args.episodes} and {args.max_episode_steps}."
        )
    elif Path(args.output).exists() and not Path(args.output).is_dir():
        problem = f"--output {args.output!r} is a file; pass a folder."
    else:
        try:
            check_test_seed(args.test_seed, args.episodes)
        except ValueError as error:
            problem = str(error)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        return ensemble(Path(args.output), args.config, tuple(args.seeds), fit_flags, args.palette, args.episodes,
                        args.test_seed, args.max_episode_steps)  # fmt: skip
    except RunLockedError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
