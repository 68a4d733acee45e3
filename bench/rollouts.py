"""Rollout steps/s with each architecture's (untrained) policy acting: one env in this
process, and several env workers stepped as one group (every worker at once, then
the forward pass) or as two groups in turn (one group's forward pass while the other steps).

The learner acts every step (beta = 0) with batched inference in the main process;
the expert labels every state in the env workers. torch's threads are what
``rollout`` gives the policy (every core at num_envs 1; the cores the workers
leave beside them), as in ``fit`` and ``evaluate``. Episodes are capped so each
measurement is short.

    python bench/rollouts.py [--steps 400] [--episodes 4]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from dagger_lightning.dagger.rollout import make_vector_env, rollout  # noqa: E402
from dagger_lightning.models import ARCHITECTURES  # noqa: E402

# (label, num_envs, groups): the columns, in the order they are measured.
SETUPS = (("1 env", 1, 1), ("2 envs, 1 group", 2, 1), ("2 envs, 2 groups", 2, 2), ("4 envs, 2 groups", 4, 2))


def steps_per_second(name: str, num_envs: int, groups: int, steps: int, episodes: int) -> float:
    policy = ARCHITECTURES[name]()
    envs = make_vector_env(num_envs, "normal", steps, groups=groups)
    try:
        rollout(envs, [0] * num_envs, policy=policy, beta=0.0, mix_seed=0)  # warm-up
        start = time.perf_counter()
        results = rollout(envs, list(range(max(episodes, num_envs))), policy=policy, beta=0.0, mix_seed=0)
        elapsed = time.perf_counter() - start
    finally:
        envs.close()
    return sum(r.length for r in results) / elapsed


def measure(steps: int = 400, episodes: int = 4) -> dict[str, dict[str, float]]:
    """Steps/s per architecture and setup (``SETUPS``)."""
    return {
        name: {label: steps_per_second(name, n, groups, steps, episodes) for label, n, groups in SETUPS}
        for name in ARCHITECTURES
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=400, help="step cap per episode")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per measurement")
    args = parser.parse_args()
    labels = [label for label, *_ in SETUPS]
    print(f"{'architecture':<20} " + " ".join(f"{label:>17}" for label in labels) + f" {'1 -> 2 envs':>12}")
    for name, speeds in measure(args.steps, args.episodes).items():
        ratio = speeds["2 envs, 2 groups"] / speeds["1 env"]
        print(f"{name:<20} " + " ".join(f"{speeds[label]:>17.0f}" for label in labels) + f" {ratio:>11.2f}x")


if __name__ == "__main__":
    main()
