"""Env workers that drive whole episodes, the learner's forward pass included.

``EnvGroups`` keeps the learner in the main process: at every step each worker
sends its frame over a pipe, waits for the batched forward pass and gets its
action back. On 2 cores that main process (forward pass, bookkeeping, two pipe
round trips a step) is the critical path, and the three processes take turns on
two cores, so two envs drove fewer steps per second than one (``bench/rollouts.py``).

Here each worker holds its own copy of the round's rule, the learner inside it,
shipped once per rollout, and runs ``rollout`` on its own envs in its own process;
the main process hands out seeds and commits the episodes as they come back.
Nothing crosses a pipe per step, so the rollout scales with the workers until the
cores run out. Each worker's torch gets one thread (``make_vector_env``).

Workers are forked from a forkserver that has imported ``preload`` (torch, Lightning, the
learners, the env and the renderer's kernels), so the workers share those pages instead of
each importing them again (the server imports once, before its first fork; each fork then
takes milliseconds; ``fit`` and ``evaluate`` start it before they import torch, ``launch``);
where the platform has no forkserver they are spawned (``server.worker_context``).

An episode's draws come from its own seed (``rollout``), and the learner forwards
each frame alone on one thread (``models.base.frame_by_frame``), so an episode is the
same wherever it runs and whatever episodes share its worker. A policy on an accelerator stays in the main process
(``EnvGroups``): the workers would each need a device context of their own.
"""

from __future__ import annotations

import os
import pickle
import time
import traceback
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import wait

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import CloudpickleWrapper, concatenate, create_empty_array

from dagger_lightning.dagger.server import worker_context


class EnvWorkerDied(RuntimeError):
    """An env worker process ended in the middle of a rollout."""


class EnvWorkerFailed(RuntimeError):
    """An env worker raised while it drove an episode (its traceback is the message's end)."""


def worker_died(processes: list) -> EnvWorkerDied:
    """The error for a worker's death (a pipe broke mid-call), naming the dead among ``processes``."""
    for _ in range(20):  # the broken pipe can come before the dead worker is reaped
        dead = [(p.pid, p.exitcode) for p in processes if not p.is_alive()]
        if dead or not processes:
            break
        time.sleep(0.05)
    who = ", ".join(f"pid {pid} (exit code {code})" for pid, code in dead) or "a worker"
    return EnvWorkerDied(
        f"An env worker process died mid-rollout: {who}; episodes already committed are kept, and "
        "`fit ... --ckpt_path last` drives the rest again."
    )


class LiveSyncVectorEnv(SyncVectorEnv):
    """A ``SyncVectorEnv`` (autoreset disabled) whose ``step(actions, idle)`` leaves the slots
    marked in ``idle`` untouched: not stepped, reward 0, not ended, nothing in the info.
    Without ``idle`` it steps every slot, as a ``SyncVectorEnv`` does.

    A rollout passes the slots it has no episode for (``rollout._Slots.idle``), and resets a
    slot only when an episode starts in it. Before, such a slot was reset without a seed
    and stepped on, the expert driving, and every step rendered a frame nobody used: a
    rollout of 2 episodes in 4 slots rendered twice the frames it kept.
    """

    def __init__(self, env_fns, **kwargs) -> None:
        super().__init__(env_fns, autoreset_mode=AutoresetMode.DISABLED, **kwargs)
        # A slot never reset still has an observation in the batch: zeros (CarRacing's Box space;
        # a Dict space would need its own empty entry per slot).
        self._env_obs = list(create_empty_array(self.single_observation_space, n=self.num_envs, fn=np.zeros))

    def step(self, actions, idle=None):
        idle = np.zeros(self.num_envs, dtype=bool) if idle is None else idle
        ended = self._autoreset_envs.copy()  # an idle slot's env stays as ended as it was
        infos: dict = {}
        for i, env in enumerate(self.envs):
            if idle[i]:
                self._rewards[i], self._terminations[i], self._truncations[i] = 0.0, False, False
                continue
            assert not self._autoreset_envs[i], f"slot {i}'s episode ended and it was not reset"  # as SyncVectorEnv
            self._env_obs[i], self._rewards[i], self._terminations[i], self._truncations[i], info = env.step(actions[i])
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset_envs = np.where(idle, ended, self._terminations | self._truncations)
        return (
            np.copy(self._observations) if self.copy else self._observations,
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )


class EpisodeWorkers:
    """Worker processes, ``sizes[i]`` labelled envs in worker ``i``, that drive the episodes
    ``rollout`` hands them with the rule it ships (see the module's docstring); torch gets
    ``threads`` threads in each; ``start_method`` is ``server.worker_context``'s."""

    def __init__(self, sizes: list[int], env_fn: Callable, threads: int = 1, start_method: str | None = None) -> None:
        if not sizes or min(sizes) < 1:
            raise ValueError(f"EpisodeWorkers needs at least one worker and one env in each, got {sizes}.")
        context = worker_context(start_method)
        self.sizes = list(sizes)
        self.num_envs = sum(sizes)
        self.processes, self.pipes = [], []
        self.closed = False
        for size in sizes:
            parent, child = context.Pipe()
            process = context.Process(
                target=_serve, args=(child, CloudpickleWrapper(env_fn), size, threads, dict(os.environ)), daemon=True
            )
            process.start()
            child.close()
            self.processes.append(process)
            self.pipes.append(parent)

    def run(self, queue: list[tuple[int, int]], job: dict, on_result: Callable[[int, object], None]) -> None:
        """Drive the ``(index, seed)`` episodes of ``queue`` with ``job`` (``rollout``'s rule and
        recording), each started in whichever worker's env is free; ``on_result(index, result)``
        for each as it ends."""
        if self.closed:
            raise RuntimeError("These env workers are closed.")
        shipped = pickle.dumps(("job", job), protocol=pickle.HIGHEST_PROTOCOL)  # pickled once for all
        try:
            for pipe, dealt in zip(self.pipes, deal(queue, self.sizes)):
                self._guard(lambda pipe=pipe, dealt=dealt: (pipe.send_bytes(shipped), pipe.send(("go", dealt))))
            self._drive(queue, on_result)
        except BaseException:  # a caller's error (a commit, ^C) too: the workers are mid-episode, end them
            self.close(terminate=True)
            raise

    def _drive(self, queue: list[tuple[int, int]], on_result: Callable[[int, object], None]) -> None:
        """Answer the workers until each has said it is idle."""
        busy = set(range(len(self.pipes)))
        while busy:
            waiting = {self.pipes[w]: w for w in busy}
            ready = wait([*waiting, *(self.processes[w].sentinel for w in busy)])
            for worker in sorted(waiting[r] for r in ready if r in waiting):
                pipe = self.pipes[worker]
                message, payload = self._guard(pipe.recv)
                if message == "want":  # a slot is free: the next seed, or None when all are handed out
                    self._guard(lambda pipe=pipe: pipe.send(("seed", queue.pop(0) if queue else None)))
                elif message == "episode":
                    on_result(*payload)
                elif message == "idle":
                    busy.discard(worker)
                else:  # "error"
                    self._failed(payload)
            dead = [w for w in waiting.values() if not self.processes[w].is_alive()]
            for worker in dead:  # what it sent before it ended still counts: its episodes, its error
                self._drain(worker, on_result)
            if dead:
                self._guard(_raise_eof)

    def _drain(self, worker: int, on_result: Callable[[int, object], None] | None = None) -> None:
        """Take the messages an ended worker left in its pipe: each episode (dropped without
        ``on_result``), then its error if any, raised."""
        pipe = self.pipes[worker]
        try:
            while pipe.poll():
                message, payload = pipe.recv()
                if message == "episode" and on_result is not None:
                    on_result(*payload)
                elif message == "error":
                    self._failed(payload)
        except (EOFError, OSError):
            pass

    def _failed(self, traceback_text: str) -> None:
        self.close(terminate=True)
        raise EnvWorkerFailed(f"An env worker raised while it drove an episode:\n{traceback_text}")

    def _guard(self, call: Callable):
        """``call()``, a worker's death (its pipe breaks) turned into one sentence naming it, or
        into the error it sent before it ended (an env that failed to build, say)."""
        try:
            return call()
        except (EOFError, ConnectionError, BrokenPipeError) as error:
            died = worker_died(self.processes)
            for worker in range(len(self.pipes)):  # a traceback sent before the end is the better report
                self._drain(worker)
            self.close(terminate=True)
            raise died from error

    def close(self, terminate: bool = False) -> None:
        if self.closed:
            return
        self.closed = True
        for pipe, process in zip(self.pipes, self.processes):
            if not terminate and process.is_alive():
                try:
                    pipe.send(("close", None))
                except (BrokenPipeError, ConnectionError):
                    pass
        for process in self.processes:
            process.join(timeout=0.0 if terminate else 10.0)
            if process.is_alive():
                process.terminate()
                process.join()
        for pipe in self.pipes:
            pipe.close()


def deal(queue: list, sizes: list[int]) -> list[list]:
    """The first episodes of ``queue`` (popped from it), dealt a slot at a time round workers of
    ``sizes`` env slots, so a short queue (a validation of two episodes) is spread over the cores
    instead of batched in one worker; later episodes go to whichever slot frees first."""
    dealt: list[list] = [[] for _ in sizes]
    for slot in range(max(sizes)):
        for worker, size in enumerate(sizes):
            if slot < size and queue:
                dealt[worker].append(queue.pop(0))
    return dealt


def _raise_eof() -> None:
    raise EOFError("an env worker's process ended")


class _Feed:
    """A worker's queue of episodes to start: asked of the main process one seed at a time, so a
    free env slot in any worker takes the next episode (``rollout``'s slots read a queue's truth
    and ``pop(0)``)."""

    def __init__(self, pipe, dealt: list[tuple[int, int]] | None) -> None:
        self.pipe = pipe
        self.dealt = list(dealt or [])  # the first episodes, dealt by the main process
        self.next: tuple[int, int] | None = None
        self.empty = False

    def __bool__(self) -> bool:
        if self.next is None and self.dealt:
            self.next = self.dealt.pop(0)
        if self.next is None and not self.empty:
            self.pipe.send(("want", None))
            _, self.next = self.pipe.recv()
            self.empty = self.next is None
        return self.next is not None

    def pop(self, _: int = 0) -> tuple[int, int]:
        item, self.next = self.next, None
        return item


def _serve(pipe, env_fn: CloudpickleWrapper, count: int, threads: int, environ: dict[str, str]) -> None:
    """A worker's loop: keep the job it is sent; on ``go``, drive episodes until none is left.
    ``environ`` is the main process's environment when it started the worker (a forked
    worker has the forkserver's, from when that started)."""
    os.environ.clear()
    os.environ.update(environ)
    from dagger_lightning.dagger.rollout import drive

    def sent(index: int, result) -> None:  # an episode's end: its result, record and all, to the main process
        pipe.send(("episode", (index, result)))

    envs = None
    try:
        envs = LiveSyncVectorEnv([env_fn.fn] * count)
        job: dict = {}
        while True:
            message, payload = pipe.recv()
            if message == "close":
                break
            if message == "job":
                job = payload
                _set_threads(threads)
                continue
            drive(envs, _Feed(pipe, payload), {}, **{**job, "rec": replace(job["rec"], on_episode=sent)})
            pipe.send(("idle", None))
    except KeyboardInterrupt:
        pass
    except BaseException:  # noqa: BLE001 (anything the main process must hear of, as text)
        try:
            pipe.send(("error", traceback.format_exc()))
        except (BrokenPipeError, ConnectionError):
            pass
    finally:
        if envs is not None:
            envs.close()
        pipe.close()


def _set_threads(threads: int) -> None:
    """The worker's torch threads, once the job (a learner) has imported torch."""
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
