"""The same-budget race: 4 DAgger rounds of ~2,000 steps with the FF learner, then a test on 5 seeds.

The budget the imitation library's DAgger was given when it was measured against
this project (imitation 1.0.1 on this machine: 543 s, 8.6 GB, 499 return; the
targets here are <= 60 s, <= 0.5 GB and >= 900). Wall time covers `fit` and
`evaluate` as a user runs them (process start included); memory is the peak of
the summed proportional set size (PSS, so pages the env workers share with each
other count once) of every process of the run, sampled every 0.1 s, and at that peak
the main process's share and its env workers'.

    python bench/race.py [--num_envs N [N ...]] [--pairs K]

With several ``--num_envs`` the races alternate, ``--pairs`` times, and the rows give each
setting's medians and every race's figures (the same learner per setting: a race is
deterministic per commit and env count).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

RACE = ["--dagger.rounds", "4", "--dagger.episodes_per_round", "2", "--dagger.max_episode_steps", "1000",
        "--dagger.validation_episodes", "1", "--trainer.logger", "false",
        "--trainer.enable_progress_bar", "false"]  # fmt: skip
TEST_EPISODES, TEST_SEED = 5, 1000


def tree_pss(root: int) -> tuple[int, int]:
    """PSS in bytes of ``root`` and of its descendants (the env workers), summed."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    own, descendants, todo = 0, 0, [root]
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            lines = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
        except OSError:
            continue
        pss = sum(int(line.split()[1]) * 1024 for line in lines if line.startswith("Pss:"))
        if pid == root:
            own += pss
        else:
            descendants += pss
    return own, descendants


def _run_measured(command: list[str]) -> tuple[float, tuple[int, int]]:
    """(wall seconds, (main process, its descendants) PSS bytes at the peak of their sum) of one command."""
    peak = [(0, 0)]
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def sample() -> None:
        while process.poll() is None:
            peak[0] = max(peak[0], tree_pss(process.pid), key=sum)
            time.sleep(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    _, stderr = process.communicate()
    sampler.join()
    if process.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:4])} failed: {stderr[-2000:]}")
    return time.perf_counter() - start, peak[0]


def _slots(flag: str, num_envs: int | None) -> list[str]:
    """``flag num_envs``, or nothing for the command's default."""
    return [] if num_envs is None else [flag, str(num_envs)]


def race(num_envs: int | None = None) -> dict:
    """One race in a temporary folder, with ``num_envs`` env slots in fit and evaluate (None: their defaults):
    its fit and test seconds, (main, workers) PSS peak, test result and labels."""
    with tempfile.TemporaryDirectory() as root:
        fit = [sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml", *RACE,
               *_slots("--dagger.num_envs", num_envs), "--trainer.default_root_dir", root]  # fmt: skip
        fit_s, fit_peak = _run_measured(fit)
        out = Path(root) / "test.json"
        evaluate = [sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path",
                    str(Path(root) / "checkpoints" / "last.ckpt"), "--episodes", str(TEST_EPISODES), "--seed",
                    str(TEST_SEED), "--no_progress", "--output", str(out), *_slots("--num_envs", num_envs)]  # fmt: skip
        eval_s, eval_peak = _run_measured(evaluate)
        result = json.loads(out.read_text())
        steps = sum(s["rows"] for s in json.loads((Path(root) / "data" / "manifest-rank00.json").read_text())["shards"])
    return {"fit_s": fit_s, "eval_s": eval_s, "peak": _peak(fit_peak, eval_peak), "result": result, "labels": steps}


def measure() -> list[tuple[str, str]]:
    """Rows of (measurement, value) from one race with the commands' default env slots."""
    figures = race()
    fit_s, eval_s, result, steps = figures["fit_s"], figures["eval_s"], figures["result"], figures["labels"]
    return [
        ("race (4 rounds x ~2,000 steps, FF) fit + test wall time", f"{fit_s + eval_s:.0f} s (fit {fit_s:.0f} s)"),
        ("race peak memory (summed PSS, every process: main + env workers)",
         "{:.2f} GB ({:.2f} + {:.2f})".format(*(x / 1e9 for x in figures["peak"]))),
        ("race test return (last.ckpt, 5 test seeds)",
         f"{result['mean_return']:.1f} +- {result['std_return']:.1f} (min {result['min_return']:.1f}), "
         f"{steps} labels"),
    ]  # fmt: skip


def _peak(*peaks: tuple[int, int]) -> tuple[int, int, int]:
    """(total, main, workers) of the largest of the (main, workers) peaks."""
    main, workers = max(peaks, key=sum)
    return main + workers, main, workers


def compare(settings: list[int], pairs: int) -> list[tuple[str, str]]:
    """Rows of the races with each of ``settings`` env slots, alternated ``pairs`` times: per setting the
    median wall time and peak, and every race's (wall seconds, GB, test return)."""
    runs: dict[int, list[dict]] = {n: [] for n in settings}
    for _ in range(pairs):
        for n in settings:
            runs[n].append(race(n))
    rows = []
    for n, figures in runs.items():
        walls = [f["fit_s"] + f["eval_s"] for f in figures]
        peaks = [f["peak"][0] / 1e9 for f in figures]
        each = "; ".join(f"{w:.0f} s, {p:.2f} GB, {f['result']['mean_return']:.1f}" for w, p, f in
                         zip(walls, peaks, figures))  # fmt: skip
        rows.append((f"race, {n} env slot(s): median wall / median peak (each race: wall, peak, return)",
                     f"{statistics.median(walls):.0f} s / {statistics.median(peaks):.2f} GB ({each})"))  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num_envs", type=int, nargs="+", help="env slots of fit and evaluate (default: theirs)")
    parser.add_argument("--pairs", type=int, default=1, help="rounds of the settings in turn (with --num_envs)")
    args = parser.parse_args()
    rows = compare(args.num_envs, args.pairs) if args.num_envs else measure()
    for key, value in rows:
        print(f"{key:<58}  {value}")


if __name__ == "__main__":
    main()
