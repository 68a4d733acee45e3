"""Rollout steps/s with each architecture's (untrained) policy acting: one env in this
process; two and four envs in env workers (one per core, ``EpisodeWorkers``, the default)
that each drive whole episodes with their own copy of the learner, each frame forwarded
alone (``models.base.frame_by_frame``); and, as before, two workers stepped in turn while
the learner runs batched in the main process (``inference="main"``, ``EnvGroups``).

The learner acts every step (beta = 0); the expert labels every state. torch's threads
are what ``fit`` and ``evaluate`` give the policy: one at num_envs 1 and in each env
worker, and in the main-process setup the cores the workers leave. Each measurement drives
8 whole episodes (up to 1,000 steps), as a round's rollouts do. The default until 2026-12-24,
4 episodes capped at 400 steps, was too short: the learner's trip to the workers at each
rollout's start weighed on it, and FF read 1.23x from 1 to 2 envs where whole episodes gave
1.93x, measured right after (docs/results/bench/2026-12-24.md).

Then the idle slots: 3 expert-driven episodes in a vector env of 2 slots in this process,
as a round's tail leaves slots without an episode. Before, such a slot was stepped on (the
expert driving a seedless track, every frame rendered); ``LiveSyncVectorEnv`` leaves it alone.

Last, the workers' start: in a fresh process each (as ``fit`` and ``evaluate`` start theirs),
two workers started and a 20-step episode driven in each by the quickstart's learner, spawned
(before) or forked from the preloaded forkserver (now, the server's own start included), in
alternated pairs: the seconds to the episodes' end and the workers' summed PSS then (the
forkserver's included).

And the command's start: ``evaluate`` of the expert on two 20-step episodes in two workers, the
whole command timed from outside, through ``cli.main`` as the entry point was (before: the
forkserver starts when the first worker is asked for, after torch and Lightning are imported)
and through ``launch`` (now: the forkserver starts first, its imports beside the command's).
The same command with one env (no worker: the episodes run in the main process), two at once as
the test suite's two workers run them: with the forkserver started regardless (before) and with
none (now, since ``launch`` reads ``--num_envs 1``), the seconds until both have ended.

    python bench/rollouts.py [--steps 1000] [--episodes 8] [--pairs 2] [--architectures feedforward ...]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import race  # noqa: E402  (bench/ is the script's folder)
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

from dagger_lightning.dagger.rollout import env_factory, make_vector_env, rollout  # noqa: E402
from dagger_lightning.dagger.workers import EpisodeWorkers, LiveSyncVectorEnv  # noqa: E402
from dagger_lightning.models import ARCHITECTURES  # noqa: E402

# (label, num_envs, make_vector_env's settings): the columns, in the order they are measured.
SETUPS = (
    ("1 env", 1, {}),
    ("2 envs", 2, {}),
    ("4 envs", 4, {}),
    ("2 envs, main infers", 2, {"inference": "main", "groups": 2}),
)


def measure_architecture(name: str, steps: int, episodes: int, pairs: int) -> dict[str, list[float]]:
    """Steps/s of every setup, ``pairs`` times in turn (the envs of all setups started once), so
    each round of the setups sees the same hour of a machine that drifts."""
    policy = ARCHITECTURES[name]()
    speeds: dict[str, list[float]] = {label: [] for label, *_ in SETUPS}
    envs = {}
    try:
        for label, num_envs, settings in SETUPS:
            envs[label] = make_vector_env(num_envs, "normal", steps, **settings)
            rollout(envs[label], [0] * num_envs, policy=policy, beta=0.0, mix_seed=0)  # warm-up
        for _ in range(pairs):
            for label, num_envs, _ in SETUPS:
                seeds = list(range(max(episodes, num_envs)))
                start = time.perf_counter()
                results = rollout(envs[label], seeds, policy=policy, beta=0.0, mix_seed=0)
                speeds[label].append(sum(r.length for r in results) / (time.perf_counter() - start))
    finally:
        for vector_env in envs.values():
            vector_env.close()
    return speeds


def measure(
    steps: int = 1000, episodes: int = 8, pairs: int = 2, names: tuple[str, ...] = tuple(ARCHITECTURES)
) -> dict[str, dict[str, list[float]]]:
    """Steps/s per architecture of ``names`` and setup (``SETUPS``), one figure per round of the setups."""
    return {name: measure_architecture(name, steps, episodes, pairs) for name in names}


def idle_slots(steps: int = 400, pairs: int = 3) -> list[tuple[float, float]]:
    """(before, now) steps/s of the episodes driven, ``pairs`` times in turn: 3 episodes in 2
    slots, the idle slot stepped (a plain ``SyncVectorEnv``) or left alone (``LiveSyncVectorEnv``)."""
    make = env_factory("normal", steps)
    before = SyncVectorEnv([make] * 2, autoreset_mode=AutoresetMode.DISABLED)
    now = LiveSyncVectorEnv([make] * 2)
    timings = []
    try:
        for _ in range(pairs):
            pair = []
            for envs in (before, now):
                start = time.perf_counter()
                results = rollout(envs, [0, 1, 2], policy=None, beta=1.0)
                pair.append(sum(r.length for r in results) / (time.perf_counter() - start))
            timings.append((pair[0], pair[1]))
    finally:
        before.close()
        now.close()
    return timings


def idle_row(timings: list[tuple[float, float]]) -> tuple[str, str]:
    return ("rollout steps/s, 3 episodes in 2 slots, one core: idle slot stepped (before) / left idle",
            _before_now(timings))  # fmt: skip


def _before_now(timings: list[tuple[float, float]], digits: int = 0, unit: str = "") -> str:
    """The cell of (before, now) pairs measured side by side: the median of each, then the median
    of now / before with its range."""
    median, low, high = _ratios(timings)
    before, now = (statistics.median(t) for t in zip(*timings))
    return f"{before:.{digits}f} / {now:.{digits}f}{unit} ({median:.2f}x, {low:.2f}-{high:.2f})"


def start_once(start_method: str) -> dict[str, float]:
    """Seconds from two workers' start to the end of a 20-step learner-driven episode in each,
    and the summed PSS in MB of this process's descendants then (the workers, a forkserver)."""
    from dagger_lightning.models import FeedForwardPolicy

    policy = FeedForwardPolicy()
    start = time.perf_counter()
    envs = EpisodeWorkers([1, 1], env_factory("normal", 20), start_method=start_method)
    try:
        rollout(envs, [0, 1], policy=policy, beta=0.0)
        seconds = time.perf_counter() - start
        pss = race.tree_pss(os.getpid())[1] / 2**20
    finally:
        envs.close()
    return {"seconds": seconds, "pss_mb": pss}


def _run(command: list[str], what: str) -> tuple[str, float]:
    """A bench subprocess's stdout and wall seconds; its stderr's end in the error if it fails."""
    start = time.perf_counter()
    out = subprocess.run(command, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"the {what} bench failed: {out.stderr[-2000:]}")
    return out.stdout, time.perf_counter() - start


def worker_starts(pairs: int = 3) -> list[tuple[dict, dict]]:
    """(spawned, forked) ``start_once`` figures, each in a fresh process, ``pairs`` times in turn."""

    def once(method: str) -> dict:
        stdout, _ = _run([sys.executable, __file__, "--start_only", method], f"worker start ({method})")
        return json.loads(stdout.strip().splitlines()[-1])

    return [(once("spawn"), once("forkserver")) for _ in range(pairs)]


def start_rows(figures: list[tuple[dict, dict]]) -> list[tuple[str, str]]:
    """Table rows of ``worker_starts``: the seconds and the PSS, before / now (``_before_now``)."""
    label = "2 env workers started + a 20-step episode each, {}: spawned (before) / forked from preload (now / before)"
    return [
        (label.format(name), _before_now([(before[key], now[key]) for before, now in figures], digits, unit))
        for key, name, unit, digits in (("seconds", "seconds", " s", 1), ("pss_mb", "PSS", " MB", 0))
    ]


def evaluate_args(num_envs: int) -> list[str]:
    """``evaluate`` of the expert on two 20-step episodes in ``num_envs`` env slots."""
    return ["evaluate", "--policy", "expert", "--episodes", "2", "--num_envs", str(num_envs), "--max_episode_steps",
            "20", "--no_progress"]  # fmt: skip


ENTRY_POINTS = {  # before: the entry point as it was; now: python -m dagger_lightning
    "before": [sys.executable, "-c", "from dagger_lightning.cli import main; main()"],
    "now": [sys.executable, "-m", "dagger_lightning"],
}


def launch_starts(pairs: int = 3) -> list[tuple[float, float]]:
    """(before, now) seconds of the whole ``evaluate`` command in 2 workers, ``pairs`` times in turn."""
    before, now = ([*entry, *evaluate_args(2)] for entry in ENTRY_POINTS.values())
    return [(_run(before, "command start")[1], _run(now, "command start")[1]) for _ in range(pairs)]


ONE_ENV_ENTRY = {  # before: the server started for any fit or evaluate; now: launch, which reads --num_envs 1
    "before": [sys.executable, "-c", "from dagger_lightning.dagger.server import start_server; start_server(); "
               "from dagger_lightning.cli import main; main()"],
    "now": ENTRY_POINTS["now"],
}  # fmt: skip


def _two_at_once(command: list[str]) -> float:
    """Seconds until two copies of ``command``, started together, have both ended."""
    start = time.perf_counter()
    runs = [subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for run in runs:
        _, err = run.communicate()
        if run.returncode != 0:
            raise RuntimeError(f"the one-env command bench failed: {err[-2000:]}")
    return time.perf_counter() - start


def one_env_starts(pairs: int = 3) -> list[tuple[float, float]]:
    """(before, now) seconds of two one-env ``evaluate`` commands at once, ``pairs`` times in turn."""
    before, now = ([*entry, *evaluate_args(1)] for entry in ONE_ENV_ENTRY.values())
    return [(_two_at_once(before), _two_at_once(now)) for _ in range(pairs)]


def one_env_row(timings: list[tuple[float, float]]) -> tuple[str, str]:
    return ("two 1-env `evaluate`s of 2 expert episodes of 20 steps at once, both ended: forkserver started anyway "
            "(before) / none (now / before)", _before_now(timings, 1, " s"))  # fmt: skip


def launch_row(timings: list[tuple[float, float]]) -> tuple[str, str]:
    return ("`evaluate` of 2 expert episodes of 20 steps in 2 workers, whole command: forkserver started at the "
            "first worker (before) / by the entry point, before torch (now / before)",
            _before_now(timings, 1, " s"))  # fmt: skip


def scaling(speeds: dict[str, list[float]]) -> tuple[float, float, float]:
    """The 1 -> 2 envs ratio: median and range over the rounds (each round's two figures side by side)."""
    return _ratios(zip(speeds["1 env"], speeds["2 envs"]))


def _ratios(pairs) -> tuple[float, float, float]:
    """Median, min and max of ``second / first`` over (first, second) pairs measured side by side."""
    ratios = [second / first for first, second in pairs]
    return statistics.median(ratios), min(ratios), max(ratios)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=1000, help="step cap per episode")
    parser.add_argument("--episodes", type=int, default=8, help="episodes per measurement")
    parser.add_argument("--pairs", type=int, default=2, help="rounds of the setups, in turn")
    parser.add_argument(
        "--architectures", nargs="+", choices=tuple(ARCHITECTURES), default=tuple(ARCHITECTURES),
        help="the policies whose rollouts are measured (default: all); the rows after the table run regardless",
    )  # fmt: skip
    parser.add_argument("--start_only", choices=("spawn", "forkserver"), help=argparse.SUPPRESS)
    parser.add_argument("--launch_only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.start_only:  # one worker_starts measurement, in this fresh process
        print(json.dumps(start_once(args.start_only)))
        return
    if args.launch_only:  # the command-start rows alone
        print("{}: {}".format(*launch_row(launch_starts(args.pairs))))
        print("{}: {}".format(*one_env_row(one_env_starts(args.pairs))))
        return
    labels = [label for label, *_ in SETUPS]
    print(f"steps/s, median of {args.pairs} rounds of the setups in turn; 1 -> 2 envs: median ratio (range)")
    print(f"{'architecture':<20} " + " ".join(f"{label:>19}" for label in labels) + f" {'1 -> 2 envs':>20}")
    for name, speeds in measure(args.steps, args.episodes, args.pairs, tuple(args.architectures)).items():
        median, low, high = scaling(speeds)
        cells = " ".join(f"{statistics.median(speeds[label]):>19.0f}" for label in labels)
        print(f"{name:<20} {cells} {f'{median:.2f}x ({low:.2f}-{high:.2f})':>20}")
    label, value = idle_row(idle_slots(pairs=args.pairs))
    print(f"{label}: {value}")
    for label, value in start_rows(worker_starts(args.pairs)):
        print(f"{label}: {value}")
    print("{}: {}".format(*launch_row(launch_starts(args.pairs))))
    print("{}: {}".format(*one_env_row(one_env_starts(args.pairs))))


if __name__ == "__main__":
    main()
