"""Crash points: named places where a test can SIGKILL the process.

Crash safety is a claim about every moment of a run, so the tests kill real
``fit`` subprocesses at the moments that matter (half-way through a shard
write, between episodes of a rollout, mid-epoch) instead of hoping a timer lands
there. Set ``DAGGER_LIGHTNING_CRASH_AT=name:N`` and the process kills itself
with SIGKILL the N-th time it passes ``crash_point(name)`` (N defaults to 1);
``DAGGER_LIGHTNING_CRASH_SIGNAL=SIGTERM`` sends that signal instead (a scheduler's stop).
Unset, a crash point costs one dictionary look-up.

``DAGGER_LIGHTNING_DISK_FULL_AT=file-write:N`` makes the N-th file write fail as
a full disk does (``OSError`` ENOSPC, before the file is renamed into place), so
the tests can fill the disk at any write of a run.
"""

from __future__ import annotations

import errno
import os
import signal

ENV_VAR = "DAGGER_LIGHTNING_CRASH_AT"
SIGNAL_VAR = "DAGGER_LIGHTNING_CRASH_SIGNAL"
DISK_FULL_VAR = "DAGGER_LIGHTNING_DISK_FULL_AT"
POINTS = (
    "file-write",  # a data or checkpoint file is written but not yet renamed into place
    "episode-committed",  # an episode's shard is in the manifest; the rollout goes on
    "train-batch",  # a training batch has been stepped
    "resume-point",  # a round's resume point is written; none of its episodes is driven yet
)
_hits: dict[tuple[str, str], int] = {}


def _reached(var: str, name: str) -> bool:
    """Whether the point ``name`` is passed for the N-th time that ``var`` names."""
    spec = os.environ.get(var)
    if not spec:
        return False
    target, _, count = spec.partition(":")
    if target != name:
        return False
    _hits[var, name] = _hits.get((var, name), 0) + 1
    return _hits[var, name] == int(count or 1)


def crash_point(name: str) -> None:
    """SIGKILL this process if ``DAGGER_LIGHTNING_CRASH_AT`` names this point and hit count;
    raise ENOSPC if ``DAGGER_LIGHTNING_DISK_FULL_AT`` does."""
    if _reached(ENV_VAR, name):
        os.kill(os.getpid(), signal.Signals[os.environ.get(SIGNAL_VAR, "SIGKILL")])
    if name == "file-write" and _reached(DISK_FULL_VAR, name):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
