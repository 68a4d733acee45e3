"""Env steps per second: gymnasium's renderer vs ours, side by side in one run, one core.

python bench/envs.py [--steps 1500]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from dagger_lightning.envs import make_env  # noqa: E402
from dagger_lightning.experts import PIDExpert  # noqa: E402


def steps_per_second(renderer: str, steps: int, seed: int = 0, render: bool = True) -> float:
    env = make_env("normal", renderer=renderer, render_observations=render)
    expert = PIDExpert()
    env.reset(seed=seed)
    actions = []
    for _ in range(steps):  # the same actions for every renderer
        actions.append(expert(env))
        _, _, terminated, truncated, _ = env.step(actions[-1])
        if terminated or truncated:
            env.reset(seed=seed + len(actions))
    env.reset(seed=seed)
    start = time.perf_counter()
    count = 0
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        count += 1
        if terminated or truncated:
            env.reset(seed=seed + count)
    return count / (time.perf_counter() - start)


def expert_us_per_action(steps: int = 2000) -> float:
    env = make_env("normal", render_observations=False)
    expert = PIDExpert()
    env.reset(seed=1)
    total = 0.0
    for _ in range(steps):
        t = time.perf_counter()
        action = expert(env)
        total += time.perf_counter() - t
        env.step(action)
    return total / steps * 1e6


def measure(steps: int = 600, pairs: int = 5) -> list[tuple[str, str]]:
    """Rows of (measurement, value)."""
    # Alternate the two renderers in short segments so drift in the machine's speed
    # (this VM's varies by +-20% over a minute) hits both alike; report medians.
    timed = [
        (steps_per_second("gymnasium", steps, seed=s), steps_per_second("fast", steps, seed=s)) for s in range(pairs)
    ]
    gym_sps = float(np.median([g for g, _ in timed]))
    fast_sps = float(np.median([f for _, f in timed]))
    ratios = [f / g for g, f in timed]
    ratio = float(np.median(ratios))
    physics = steps_per_second("fast", steps, render=False)
    return [
        ("env steps/s, gymnasium renderer (one core)", f"{gym_sps:.0f}"),
        ("env steps/s, fast renderer (one core)", f"{fast_sps:.0f}"),
        (
            f"ratio fast / gymnasium (median of {pairs} alternating pairs; range)",
            f"{ratio:.2f}x ({min(ratios):.2f}-{max(ratios):.2f}x)",
        ),
        ("env steps/s, no observation rendering", f"{physics:.0f}"),
        ("expert us per action", f"{expert_us_per_action():.0f}"),
    ]


def main() -> list[tuple[str, str]]:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=600, help="steps per timed segment")
    parser.add_argument("--pairs", type=int, default=5, help="alternating gymnasium/fast segments")
    args = parser.parse_args()
    rows = measure(args.steps, args.pairs)
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    return rows


if __name__ == "__main__":
    main()
