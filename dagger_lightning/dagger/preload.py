"""What the env workers' forkserver holds before it forks them (``server.worker_context``).

A spawned worker imports torch, Lightning and the env on its own and loads the fast
renderer's compiled kernels again: seconds of CPU per worker, and ~350 MB that no other
process shares. The forkserver imports this module once; each worker is then a fork of it,
and shares the pages of those modules and kernels with the others until it writes to them. The
frozen collector (``gc.freeze``) keeps the collector from touching, and so copying, those
pages in every worker.

Importing it draws one frame with the fast renderer, so the kernels are loaded here. The
frame's env is given a stand-in for pygame's clock: ``pygame.time.Clock()`` starts SDL's
timer thread, and a fork would copy SDL's belief in that thread without the thread. If
the frame cannot be drawn, the workers load the kernels themselves, as spawned ones do.
"""

from __future__ import annotations

import gc

import dagger_lightning.dagger.rollout  # noqa: F401 (the workers' loop, the expert, the env)
import dagger_lightning.models  # noqa: F401 (every learner a job can ship)
from dagger_lightning.envs.car_racing import make_env


def draw_one_frame() -> None:
    """Reset an env and step it once with the fast renderer, without pygame's clock."""
    env = make_env("normal")
    env.unwrapped.clock = object()  # not None, so the renderer makes no Clock
    try:
        env.reset(seed=0)
        env.step([0.0, 0.0, 0.0])
    finally:
        env.close()


try:
    draw_one_frame()
except Exception:  # noqa: BLE001 (an optimisation only: the workers compile what is missing)
    pass
gc.collect()
gc.freeze()
