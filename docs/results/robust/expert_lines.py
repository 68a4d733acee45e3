"""The expert under other settings of its racing line, alone and through an action set, and why a lap is missed.

Each variant is NAME[:FIELD=VALUE,...][:gas=A/B][:steering=K]: ExpertConfig fields (``line_margin=3.0``), then
optionally the action set the expert is seen through (the quantised expert, as `evaluate --policy
expert-quantised`). Episodes run with beta 1 in two env workers, no observations rendered.

    python docs/results/robust/expert_lines.py --seed 900000 --episodes 200 --output sweep.json \
        now q21:gas=0.5/1.0:steering=21 m3:line_margin=3.0
    python docs/results/robust/expert_lines.py --diagnose 900108     # the tiles no wheel touched, and where the car was
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import numpy as np  # noqa: E402

from dagger_lightning.actions import ActionSet  # noqa: E402
from dagger_lightning.dagger.rollout import make_vector_env, rollout  # noqa: E402
from dagger_lightning.envs.car_racing import make_env  # noqa: E402
from dagger_lightning.evaluation.evaluate import QuantisedExpert  # noqa: E402
from dagger_lightning.experts.pid import ExpertConfig, PIDExpert  # noqa: E402


def parse_variant(spec: str) -> tuple[str, ExpertConfig, ActionSet | None]:
    """NAME[:FIELD=VALUE,...][:gas=A/B][:steering=K] -> (name, expert settings, action set or None)."""
    name, *parts = spec.split(":")
    fields, action = {}, {}
    for part in parts:
        for pair in part.split(","):
            key, value = pair.split("=")
            if key == "gas":
                action["gas"] = tuple(float(v) for v in value.split("/"))
            elif key == "steering":
                action["steering_buckets"] = int(value)
            else:
                fields[key] = type(getattr(ExpertConfig, key))(value)
    return name, ExpertConfig(**fields), (ActionSet(**action) if action else None)


def drive(config: ExpertConfig, action_set: ActionSet | None, seeds: list[int]) -> list[dict]:
    """The episodes of the expert with ``config``, seen through ``action_set`` (None: its own actions)."""
    envs = make_vector_env(2, "normal", 1000, render_observations=False, expert=config)
    transform = None if action_set is None else QuantisedExpert(action_set).transform
    try:
        return [r.as_json() for r in rollout(envs, seeds, policy=None, beta=1.0, expert_transform=transform)]
    finally:
        envs.close()


def diagnose(seed: int, config: ExpertConfig) -> None:
    """Print the tiles no wheel touched on ``seed``, and the car's steps around them."""
    env = make_env("normal", render_observations=False)
    env.reset(seed=seed)
    expert, race = PIDExpert(config), env.unwrapped
    trace = []
    for step in range(1000):
        _, _, terminated, truncated, _ = env.step(expert(env))
        car = race.car
        trace.append((step, float(expert.track_error(env)[0]), float(np.hypot(*car.hull.linearVelocity)),
                      [sorted(t.idx for t in w.tiles) for w in car.wheels]))  # fmt: skip
        if terminated or truncated:
            break
    missed = [i for i, tile in enumerate(race.road) if not tile.road_visited]
    print(f"seed {seed}: {len(race.track)} tiles, {step + 1} steps, never touched: {missed}")
    if missed:
        touched = [s for s, *_, wheels in trace if any(missed[0] - 1 in w for w in wheels)]
        for step, cross, speed, wheels in trace[touched[-1] - 2 : touched[-1] + 10] if touched else []:
            print(f"  step {step}: {cross:+.2f} units right of the centre line, {speed:.1f} units/s, wheels on",
                  wheels)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variants", nargs="*", help="NAME[:FIELD=VALUE,...][:gas=A/B][:steering=K]")
    parser.add_argument("--seed", type=int, default=900000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--output", help="write every variant's episodes as JSON here")
    parser.add_argument("--diagnose", type=int, metavar="SEED", help="print the missed tiles of the default expert")
    args = parser.parse_args()
    if args.diagnose is not None:
        diagnose(args.diagnose, ExpertConfig())
        return
    results = {}
    for name, config, action_set in map(parse_variant, args.variants):
        episodes = drive(config, action_set, list(range(args.seed, args.seed + args.episodes)))
        returns = [e["return"] for e in episodes]
        missed = [e["seed"] for e in episodes if not e["lap_finished"]]
        results[name] = {"expert": dataclasses.asdict(config), "action_set": dataclasses.asdict(action_set)
                         if action_set else None, "episodes": episodes}  # fmt: skip
        print(f"{name:<24} {statistics.mean(returns):.1f} ± {statistics.stdev(returns) if len(returns) > 1 else 0:.1f} "
              f"(min {min(returns):.1f}, {len(episodes) - len(missed)}/{len(episodes)} laps), missed on {missed}",
              flush=True)  # fmt: skip
    if args.output:
        with open(args.output, "w") as f:
            json.dump(results, f)


if __name__ == "__main__":
    main()
