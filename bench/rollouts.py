"""Rollout steps/s with each architecture's (untrained) policy acting, at num_envs 1 and 2.

The learner acts every step (beta = 0) with batched inference in the main process;
the expert labels every state in the env workers. torch's threads are what
``rollout`` gives the policy (every core at num_envs 1; the cores the workers
leave at 2), as in ``fit`` and ``evaluate``. Episodes are capped so each
measurement is short.

    python bench/rollouts.py [--steps 400] [--episodes 2]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from dagger_lightning.dagger.rollout import make_vector_env, rollout  # noqa: E402
from dagger_lightning.models import ARCHITECTURES  # noqa: E402


def steps_per_second(name: str, num_envs: int, steps: int, episodes: int) -> float:
    policy = ARCHITECTURES[name]()
    envs = make_vector_env(num_envs, "normal", steps)
    try:
        rollout(envs, [0] * num_envs, policy=policy, beta=0.0, mix_seed=0)  # warm-up
        start = time.perf_counter()
        results = rollout(envs, list(range(episodes)), policy=policy, beta=0.0, mix_seed=0)
        elapsed = time.perf_counter() - start
    finally:
        envs.close()
    return sum(r.length for r in results) / elapsed


def measure(steps: int = 400, episodes: int = 2) -> dict[str, tuple[float, float]]:
    """Steps/s at num_envs 1 and 2 per architecture."""
    return {name: (steps_per_second(name, 1, steps, episodes), steps_per_second(name, 2, steps, episodes))
            for name in ARCHITECTURES}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=400, help="step cap per episode")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per measurement")
    args = parser.parse_args()
    print(f"{'architecture':<20} {'steps/s num_envs=1':>19} {'steps/s num_envs=2':>19} {'scaling':>8}")
    for name, (one, two) in measure(args.steps, args.episodes).items():
        print(f"{name:<20} {one:>19.0f} {two:>19.0f} {two / one:>7.2f}x")


if __name__ == "__main__":
    main()
