"""Crash points: named places where a test can SIGKILL the process.

Crash safety is a claim about every moment of a run, so the tests kill real
``fit`` subprocesses at the moments that matter (half-way through a shard
write, between episodes of a rollout, mid-epoch) instead of hoping a timer lands
there. Set ``DAGGER_LIGHTNING_CRASH_AT=name:N`` and the process kills itself
with SIGKILL the N-th time it passes ``crash_point(name)`` (N defaults to 1).
Unset, a crash point costs one dictionary look-up.
"""

from __future__ import annotations

import os
import signal

ENV_VAR = "DAGGER_LIGHTNING_CRASH_AT"
POINTS = (
    "file-write",  # a data or checkpoint file is written but not yet renamed into place
    "episode-committed",  # an episode's shard is in the manifest; the rollout goes on
    "train-batch",  # a training batch has been stepped
    "resume-point",  # a round's resume point is written; none of its episodes is driven yet
)
_hits: dict[str, int] = {}


def crash_point(name: str) -> None:
    """SIGKILL this process if ``DAGGER_LIGHTNING_CRASH_AT`` names this point and hit count."""
    spec = os.environ.get(ENV_VAR)
    if not spec:
        return
    target, _, count = spec.partition(":")
    if target != name:
        return
    _hits[name] = _hits.get(name, 0) + 1
    if _hits[name] == int(count or 1):
        os.kill(os.getpid(), signal.SIGKILL)
