"""`make bench`: every figure in one table from one run.

Env steps/s gymnasium vs ours and the ratio, expert us per action, rollout
steps/s per architecture at 1, 2 and 4 envs and with idle slots, the env workers' start
(spawned or forked from a preloaded server; bench/rollouts.py),
training samples/s per architecture (fp32, channels-last, bf16 autocast; `--compile` adds
torch.compile), the quickstart's training loop and its input pipeline (bench/training.py),
with `--quickstart` the README main job's wall time and test score, fit and evaluate as
`make run` (bench/quickstart.py, ~10 min), and with `--race` the same-budget race against
the imitation library (bench/race.py, ~2 min).

    python bench/all.py [--quickstart] [--compile] [--race]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

import torch

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import envs  # noqa: E402  (bench/ is the script's folder)
import models  # noqa: E402
import quickstart  # noqa: E402
import race  # noqa: E402
import rollouts  # noqa: E402
import training  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--quickstart", action="store_true", help="also time the quickstart fit and its test, as make run (~10 min)"
    )
    parser.add_argument("--compile", action="store_true", help="also time torch.compile training")
    parser.add_argument("--race", action="store_true", help="also run the same-budget race (~2 min)")
    parser.add_argument("--repeats", type=int, default=20, help="training steps timed per figure")
    args = parser.parse_args()
    rows = envs.measure()
    for name, speeds in rollouts.measure().items():
        cells = " / ".join(f"{statistics.median(speeds[label]):.0f}" for label, *_ in rollouts.SETUPS)
        median, low, high = rollouts.scaling(speeds)
        labels = " / ".join(label for label, *_ in rollouts.SETUPS)
        rows.append((f"rollout steps/s {name}, {labels}", f"{cells} (1 -> 2 envs {median:.2f}x, {low:.2f}-{high:.2f})"))
    rows.append(rollouts.idle_row(rollouts.idle_slots()))
    rows += rollouts.start_rows(rollouts.worker_starts())
    rows.append(rollouts.launch_row(rollouts.launch_starts()))
    rows.append(rollouts.one_env_row(rollouts.one_env_starts()))
    models.quiet()
    variants = models.VARIANTS + (("compile",) if args.compile else ())
    for name, speeds in models.measure_variants(args.repeats, variants).items():
        cells = [
            f"{speeds[v]:.0f}" + ("" if v == "fp32" else f" ({speeds[v] / speeds['fp32']:.2f}x)") for v in variants
        ]
        rows.append((f"train samples/s {name}, {' / '.join(variants)}", " / ".join(cells)))
    rows += training.measure(threads=torch.get_num_threads())
    if args.quickstart:
        rows += quickstart.measure()
    if args.race:
        rows += race.measure()
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}\n")
    width = max(len(k) for k, _ in rows)
    print(f"| {'measurement':<{width}} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for key, value in rows:
        print(f"| {key:<{width}} | {value} |")


if __name__ == "__main__":
    main()
