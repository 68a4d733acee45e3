"""How env workers start (``workers.EpisodeWorkers``), and starting their forkserver early.

This module imports nothing but the standard library, so the command line's entry point
(``launch``) can start the forkserver before it imports torch and Lightning itself: the
server's imports (``preload``) then run beside the main process's instead of after them,
when the first rollout asks for a worker.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.forkserver
import os

PRELOAD = "dagger_lightning.dagger.preload"


def worker_context(start_method: str | None = None) -> mp.context.BaseContext:
    """How env workers start: by default forked from a server that has imported ``preload``
    (its modules and the renderer's kernels shared between the workers) where the
    platform has forkserver, else spawned (each worker imports everything itself);
    ``start_method`` ``spawn`` asks for spawned ones."""
    if start_method not in (None, "forkserver", "spawn"):
        raise ValueError(f"Unknown start_method {start_method!r}; valid: forkserver, spawn.")
    if start_method == "spawn" or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    context = mp.get_context("forkserver")
    context.set_forkserver_preload([PRELOAD])
    return context


def start_server() -> bool:
    """Start the workers' forkserver now, if the platform has one and it is not running; whether
    one runs. It returns at once: the server imports ``preload`` in its own process, and a
    worker asked for before it has finished waits for it, as the first one always did. The
    server renders off-screen (``SDL_VIDEODRIVER=dummy`` unless set), as every command but
    ``drive`` does; workers take this process's environment when they start."""
    if worker_context().get_start_method() != "forkserver":
        return False
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    multiprocessing.forkserver.ensure_running()
    return True
