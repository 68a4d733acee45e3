"""Rollouts of the beta-mixed policy pi = beta * expert + (1 - beta) * learner, or of any rule.

Each step a ``Rule`` (``methods.py``) decides who acts and which states the
expert labels; DAgger's is a Bernoulli(beta) draw per step, every visited state
labelled. The draws of an episode come from its own generator,
seeded by ``(mix_seed, env seed)``, so an episode is the same whichever env slot
drives it and whichever other episodes run beside it (a resumed round collects
only its missing episodes and gets exactly the ones a run without the crash would).
(Float sums are the exception: a learner's forward pass over other batches of frames moves
its logits by ~1e-7, so where its steering is read as an expected value, an episode can drift
with the envs beside it; argmax reads and the expert's labels do not.)
Envs run in worker processes when ``num_envs > 1``, and the expert is computed
in the worker, next to the simulator state it reads (``ExpertLabels``). By
default each worker drives whole episodes with its own copy of the round's rule
and learner (``workers.EpisodeWorkers``), so nothing crosses a pipe per step. With
``inference="main"`` (a learner on an accelerator) the learner's forward pass
runs batched in the main process over gymnasium ``AsyncVectorEnv`` workers in two
groups (``EnvGroups``), each a lane of the rollout loop: the forward pass for
one lane runs while the other lane's workers step.

A policy is anything with ``act(frames) -> actions`` (uint8 ``[B, 96, 96, 3]`` ->
float32 ``[B, 3]``), or, non-stationary, ``act_at(frames, steps)`` (forward
training's ``SegmentedPolicy``), and an ``action_set``; nothing here knows the models.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Protocol

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode
from tqdm.auto import tqdm

from dagger_lightning.actions import ActionSet
from dagger_lightning.dagger.methods import BetaMixing, Rule, Step
from dagger_lightning.dagger.workers import EnvWorkerDied, EpisodeWorkers, LiveSyncVectorEnv, worker_died
from dagger_lightning.data.store import EpisodeRecord
from dagger_lightning.envs import make_env
from dagger_lightning.experts import ExpertConfig, PIDExpert


class Policy(Protocol):
    action_set: ActionSet

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class ExpertLabels(gym.Wrapper):
    """Adds ``info["expert_action"]`` (the expert's action for the new state),
    ``info["track_error"]`` (``PIDExpert.track_error``) and ``info["tiles_left"]`` (the
    track's tiles no wheel has touched yet) to reset and step."""

    def __init__(self, env: gym.Env, expert: PIDExpert | None = None) -> None:
        super().__init__(env)
        self.expert = expert or PIDExpert()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._label(info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._label(info)
        info["lap_finished"] = bool(info.get("lap_finished", False))
        return obs, reward, terminated, truncated, info

    def _label(self, info: dict) -> None:
        # The track error is for the gated methods' simulated "human".
        info["expert_action"], info["track_error"] = self.expert.label(self.env)
        race = self.env.unwrapped
        info["tiles_left"] = len(race.track) - race.tile_visited_count


# A car whose heading is more than this from the road's direction (radians) drives the wrong way.
# Off the road the expert's place on the line is the nearest point that agrees with the
# car's heading (``PIDExpert._nearest``), so only a car on the road can count as wrong-way.
WRONG_WAY_HEADING = math.pi / 2
# The expert reaches a new tile every 2-3 steps; this many steps without one is a stall.
STALL_STEPS = 50
# An episode that spends this many steps (a second of driving) stalled, or pointing against the
# road, counts as stalled or driven the wrong way; a spin that the car comes out of forwards
# takes a few steps.
FAILURE_STEPS = 50
# An episode that ends without a lap and at most this many tiles untouched went round the track
# but cut past a tile or a few (a lap is 250-350 tiles).
MISSED_TILES = 10


@dataclass
class EpisodeResult:
    """Outcome of one rollout episode (the contract's per-episode JSON fields and more).

    Attributes:
        palette: the palette the episode was driven on (a mixture draws it per episode).
        colour_gap: the largest per-channel difference between road and background,
            0..255; below ``AMBIGUOUS_GAP`` the road is hard to see even for a person.
        learner_steps, agreement_steps, compared_steps: the steps the learner drove,
            those where its classes were the expert's, and the steps where it ran.
        expert_steps: the steps the expert drove.
        perturbed_steps: the steps whose steering a perturbation burst moved
            (``methods.Perturbed`` counts them); each is also the expert's or the learner's step.
        labelled_steps: the states the expert labelled (the record's length).
        wrong_way_steps: the steps the car spent on the road pointing against its direction
            (heading error above ``WRONG_WAY_HEADING``): after a spin, a frame of the road
            looks the same both ways, and a car driving back over tiles it has visited
            loses 0.1 a step and finishes no lap.
        stalled_steps: the steps taken more than ``STALL_STEPS`` after the car last reached a
            new tile: stuck on the grass, driving the wrong way, or driving again over a
            stretch it has done (after cutting across to a part of the track it had passed).
        tiles_left: the tiles no wheel had touched when the episode ended. CarRacing ends a
            lap only once every tile is touched (its 95% rule reads the start tile, which the
            car touches at the start), so a car that cut a corner past one tile drives on over
            the lap it has done and stalls with a return of ~890 and no lap.
    """

    seed: int
    episode_return: float
    length: int
    lap_finished: bool
    palette: str = ""
    colour_gap: float = float("nan")
    learner_steps: int = 0
    agreement_steps: int = 0
    compared_steps: int = 0
    expert_steps: int = 0
    labelled_steps: int = 0
    wrong_way_steps: int = 0
    stalled_steps: int = 0
    tiles_left: int = 0
    perturbed_steps: int = 0
    record: EpisodeRecord | None = None
    video: np.ndarray | None = field(default=None, repr=False)

    def as_json(self) -> dict:
        return {
            "seed": self.seed,
            "return": round(float(self.episode_return), 3),
            "length": self.length,
            "lap_finished": self.lap_finished,
            "palette": self.palette,
            "colour_gap": round(float(self.colour_gap), 1),
            "wrong_way_steps": self.wrong_way_steps,
            "stalled_steps": self.stalled_steps,
            "tiles_left": self.tiles_left,
        }


# The ways an episode fails, each a test of its result: the one definition that summaries and
# ``evaluate``'s counts read.
FAILURES: dict[str, Callable[[EpisodeResult], bool]] = {
    "stalled": lambda r: r.stalled_steps >= FAILURE_STEPS,
    "wrong_way": lambda r: r.wrong_way_steps >= FAILURE_STEPS,
    # Round the track but no lap: CarRacing wants every tile touched.
    "missed_tiles": lambda r: not r.lap_finished and 0 < r.tiles_left <= MISSED_TILES,
}


def env_factory(
    palette: str | Sequence[str],
    max_episode_steps: int,
    render_observations: bool = True,
    render_mode: str | None = None,
    expert: ExpertConfig | None = None,
) -> Callable[[], gym.Env]:
    """A picklable thunk that makes one labelled env (for vector-env workers)."""

    def thunk() -> gym.Env:
        env = make_env(
            palette,
            max_episode_steps=max_episode_steps,
            render_observations=render_observations,
            render_mode=render_mode,
        )
        return ExpertLabels(env, PIDExpert(expert))

    return thunk


# Where the learner's forward pass runs beside env worker processes (``make_vector_env``).
INFERENCE = ("workers", "main")


class EnvGroups:
    """Vector envs of worker processes that ``rollout`` steps in turn.

    While one group's workers step their simulators, the main process runs the
    learner's forward pass for the group that has just answered, so inference and
    stepping overlap instead of taking turns (one group: the workers wait for the
    forward pass and the main process waits for them).
    """

    def __init__(self, groups: Sequence[AsyncVectorEnv]) -> None:
        self.groups = list(groups)
        self.num_envs = sum(g.num_envs for g in self.groups)

    @property
    def processes(self) -> list:
        return [p for g in self.groups for p in g.processes]

    def close(self, **kwargs) -> None:
        """Close every group, even when closing one of them raises (the first error is raised after)."""
        errors = []
        for group in self.groups:
            try:
                group.close(**kwargs)
            except Exception as error:  # noqa: BLE001 (the other groups' workers must still end)
                errors.append(error)
        if errors:
            raise errors[0]


def make_vector_env(
    num_envs: int,
    palette: str | Sequence[str],
    max_episode_steps: int,
    render_observations: bool = True,
    render_mode: str | None = None,
    expert: ExpertConfig | None = None,
    asynchronous: bool | None = None,
    groups: int = 2,
    inference: str = "workers",
    workers: int | None = None,
) -> gym.vector.VectorEnv | EnvGroups | EpisodeWorkers:
    """``num_envs`` labelled envs: worker processes (``asynchronous``, the default for more
    than one) or all in this process.

    ``inference`` says where the learner's forward pass runs beside worker processes:
    ``workers`` (the default: ``EpisodeWorkers``; the envs are spread over ``workers``
    processes, by default one per available core, as evenly as the count allows, and each
    drives whole episodes with its own copy of the learner, each frame forwarded alone) or
    ``main`` (this process, batched over every worker's frames: the choice for a learner on an
    accelerator). With ``main`` each env has a worker of its own, and the workers come in
    ``groups`` vector envs (``EnvGroups``) that rollouts step in turn; 1 gives one vector env
    whose workers all step at once.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}.")
    if groups < 1:
        raise ValueError(f"groups must be at least 1, got {groups}.")
    if inference not in INFERENCE:
        raise ValueError(f"Unknown inference {inference!r}; valid: {', '.join(INFERENCE)}.")
    if workers is not None and not 1 <= workers <= num_envs:
        raise ValueError(f"workers must be between 1 and num_envs ({num_envs}), got {workers}.")
    make = env_factory(palette, max_episode_steps, render_observations, render_mode, expert)
    if not (num_envs > 1 if asynchronous is None else asynchronous):
        return LiveSyncVectorEnv([make] * num_envs)
    if inference == "workers":
        processes = workers or min(num_envs, available_cores())
        sizes = [len(part) for part in np.array_split(np.arange(num_envs), processes)]
        return EpisodeWorkers(sizes, make, threads=1)  # as this process's own envs (_inference_threads)
    fns = [make] * num_envs
    sizes = [len(part) for part in np.array_split(np.arange(num_envs), min(groups, num_envs))]
    vectors = [AsyncVectorEnv(fns[:size], autoreset_mode=AutoresetMode.DISABLED, context="spawn") for size in sizes]
    return vectors[0] if len(vectors) == 1 else EnvGroups(vectors)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, not the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


# Env slots per core when num_envs is not given. With a batched forward pass two envs per
# worker drove 1.2-1.7x the steps of one (bench/rollouts.py, 2026-12-19, 2 cores); since each
# frame is forwarded alone (models.base.frame_by_frame) they still drive a little more
# (FF 553-602 against 510-597 steps/s, 2026-12-22; docs/design.md, "The loop").
ENVS_PER_CORE = 2


def default_num_envs(num_envs: int | None) -> int:
    """``num_envs`` if given, else ``ENVS_PER_CORE`` env slots per available core."""
    return ENVS_PER_CORE * available_cores() if num_envs is None else num_envs


@contextmanager
def _inference_threads(envs: gym.vector.VectorEnv, policy: Policy | None):
    """The torch threads of the learner's forward pass while it runs in this process; restored after.

    Beside worker processes (``inference="main"``), a core is left to each: torch's intra-op pool
    takes every core by default, and beside ``num_envs`` busy workers that oversubscribes them
    (2 cores, 2 workers, feed-forward policy: 206 steps/s with 2 threads, 256 with 1). With the
    envs in this process, one thread, as in every env worker (``make_vector_env``): the attention
    CNNs' logits moved with the thread count, and with one thread everywhere (and each frame
    forwarded alone, ``models.base.frame_by_frame``) a rollout drives the same episodes whatever
    its env count and split.
    """
    if policy is None or isinstance(envs, EpisodeWorkers):
        yield
        return
    import torch  # only the learner's process gets here, and it has torch already

    before = torch.get_num_threads()
    on_workers = isinstance(envs, (AsyncVectorEnv, EnvGroups))
    torch.set_num_threads(max(1, available_cores() - envs.num_envs) if on_workers else 1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class _Episode:
    """An episode being driven in one env slot: its draws, its counts and the frames it keeps."""

    def __init__(self, index: int, seed: int, mix_base: list[int]) -> None:
        self.index = index
        self.result = EpisodeResult(seed, 0.0, 0, False)  # palette and colour gap come with the reset
        # The per-step Bernoulli draws: the same whichever slot drives the episode.
        self.rng = np.random.default_rng([*mix_base, seed])
        self.state: dict = {}  # what the rule keeps per episode (HG-DAgger's takeover)
        self.frames: list[np.ndarray] = []
        self.expert: list[np.ndarray] = []
        self.learner: list[bool] = []
        self.steps: list[int] = []
        self.rewards: list[float] = []  # the reward of each labelled state's step
        self.last_new_tile = 0  # the step that last reached a new tile (``stalled_steps``)
        self.video: list[np.ndarray] = []


@dataclass
class _Recording:
    """What a rollout keeps of its episodes, and whom it tells when one ends."""

    keep_frames: bool
    video_episodes: int
    action_set: ActionSet
    round_index: int
    on_episode: Callable[[int, EpisodeResult], None] | None


class _Slots:
    """A vector env's slots: which episode each drives; the queue of seeds still to start and the
    results, shared by every vector env of a rollout."""

    def __init__(self, envs: gym.vector.VectorEnv, queue: list[tuple[int, int]], results: dict[int, EpisodeResult],
                 mix_base: list[int], palette: str | None):  # fmt: skip
        self.envs = envs
        self.live = isinstance(envs, LiveSyncVectorEnv)  # idle slots neither stepped nor reset
        self.queue = queue
        self.episodes: list[_Episode | None] = [None] * envs.num_envs
        self.mix_base = mix_base
        self.options = {} if palette is None else {"palette": palette}
        self.results = results

    @property
    def busy(self) -> bool:
        return any(e is not None for e in self.episodes)

    @property
    def idle(self) -> np.ndarray:
        """The slots without an episode."""
        return np.array([e is None for e in self.episodes])

    def start(
        self, slots: Sequence[int], first: bool = False
    ) -> tuple[np.ndarray | None, np.ndarray, _Privileged | None]:
        """Start the next queued episodes in ``slots``: the new obs, the reset mask, what the
        expert sees (obs and privileged reads None where no slot was reset).

        A ``LiveSyncVectorEnv`` resets only the slots that start an episode and leaves
        the others idle, unstepped. Other vector envs step every slot, so there slots
        left without an episode are reset too (seedless): a finished env is never
        stepped again without a reset, which Sync envs with autoreset DISABLED
        refuse. The first call resets every env for the same reason.
        """
        n, live = self.envs.num_envs, self.live
        mask = np.full(n, first and not live)
        seeds: list[int | None] = [None] * n
        for slot in slots:
            mask[slot] = not live
            self.episodes[slot] = None
            if self.queue:
                index, seeds[slot] = self.queue.pop(0)
                self.episodes[slot] = _Episode(index, seeds[slot], self.mix_base)
                mask[slot] = True
        if not mask.any():  # a live env's slots left idle: nothing to reset
            return None, mask, None
        with _workers_alive(self.envs):
            obs, info = self.envs.reset(seed=seeds, options={**self.options, "reset_mask": mask})
        for slot in slots:
            episode = self.episodes[slot]
            if episode is not None:
                episode.result.palette = str(info["palette"][slot])
                episode.result.colour_gap = float(info["colour_gap"][slot])
                self.results[episode.index] = episode.result
        return obs, mask, _Privileged.of(info)


@dataclass
class _Privileged:
    """What the workers read from the simulator for every slot: the expert's action and the track error."""

    expert_actions: np.ndarray
    track_error: np.ndarray

    @classmethod
    def of(cls, info: dict) -> _Privileged:
        return cls(info["expert_action"].astype(np.float32), info["track_error"].astype(np.float32))

    def merged(self, mask: np.ndarray, new: _Privileged) -> _Privileged:
        """``new`` where ``mask`` (the slots just reset), this elsewhere."""
        return _Privileged(
            np.where(mask[:, None], new.expert_actions, self.expert_actions),
            np.where(mask[:, None], new.track_error, self.track_error),
        )


@contextmanager
def _eval_mode(policy: Policy | None):
    """The learner in eval mode for the whole rollout (its ``act`` then switches nothing)."""
    training = bool(getattr(policy, "training", False))
    if training:
        policy.eval()
    try:
        yield
    finally:
        if training:
            policy.train()


@contextmanager
def _workers_alive(envs: gym.vector.VectorEnv):
    """Turn a worker's death (its pipe breaks mid-call) into one sentence naming it."""
    try:
        yield
    except (EOFError, ConnectionError) as error:
        died = worker_died(getattr(envs, "processes", []))
        _terminate(envs)
        raise died from error


def _terminate(envs: gym.vector.VectorEnv) -> None:
    """Close a vector env one of whose workers died, waiting on none of them.

    ``close(terminate=True)`` still reads a pending step's answer from every pipe
    that has something to read, and a dead worker's pipe reads as EOF; then the
    workers are ended here and the env marked closed, so no later close (or its
    finaliser) reads that pipe again.
    """
    try:
        envs.close(terminate=True)
    except Exception:  # noqa: BLE001 (closing what is left must not hide the death being reported)
        for process in getattr(envs, "processes", []):
            if process.is_alive():
                process.terminate()
            process.join()
        for pipe in getattr(envs, "parent_pipes", []):
            if pipe is not None:
                pipe.close()
        envs.closed = True


def _executed_actions(
    step: Step,
    expert_actions: np.ndarray,
    action_set: ActionSet,
    expert_transform: Callable[[np.ndarray], np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The actions the rule's decision executes, and, where the learner ran, whether
    it picked the expert's classes."""
    actions = expert_actions.copy() if expert_transform is None else expert_transform(expert_actions)
    agrees = None
    if step.learner_actions is not None:
        chosen = step.learner_actions.copy()
        if not action_set.predicts_pedals:
            chosen[:, 1:] = expert_actions[:, 1:]  # cruise control: the expert's speed loop
        actions[~step.expert_acts] = chosen[~step.expert_acts]
        # One vectorised encode per step for every env: does the learner pick the expert's classes?
        agrees = (action_set.encode(step.learner_actions) == action_set.encode(expert_actions)).all(axis=1)
    if step.steering_offset is not None:
        actions[:, 0] = np.clip(actions[:, 0] + step.steering_offset, -1.0, 1.0)
    return actions, agrees


def _observe(
    episode: _Episode, obs: np.ndarray, expert_action: np.ndarray, expert_acted: bool, labelled: bool, agrees,
    rec: _Recording,
) -> None:  # fmt: skip
    """Keep what the episode needs of the state it is in, before the step."""
    result = episode.result
    if labelled:
        result.labelled_steps += 1
        if rec.keep_frames:
            episode.frames.append(np.array(obs))
            episode.expert.append(expert_action)
            episode.learner.append(not expert_acted)
            episode.steps.append(result.length)
    if episode.index < rec.video_episodes:
        episode.video.append(np.array(obs))
    result.expert_steps += int(expert_acted)
    if agrees is not None:
        result.compared_steps += 1
        result.agreement_steps += int(agrees)
        result.learner_steps += int(not expert_acted)


def _finish(episode: _Episode, info: dict, slot: int, terminated: bool, final_obs: np.ndarray,
            rec: _Recording) -> None:  # fmt: skip
    """Close an episode: complete its result, with its labelled record and video if kept."""
    result = episode.result
    result.lap_finished = bool(info["lap_finished"][slot])
    result.tiles_left = int(info["tiles_left"][slot])
    if rec.keep_frames and episode.frames:  # a gated method may label nothing in an episode
        result.record = EpisodeRecord.labelled(
            frames=np.stack(episode.frames),
            expert_actions=np.stack(episode.expert).astype(np.float32),
            labels=rec.action_set.encode(np.stack(episode.expert)),
            learner_acted=np.array(episode.learner, dtype=bool),
            seed=result.seed,
            palette=result.palette,
            round=rec.round_index,
            steps=np.array(episode.steps),
            rewards=np.array(episode.rewards, dtype=np.float32),
            final_frame=np.array(final_obs),
            terminated=terminated,
            length=result.length,
        )
    if episode.video:
        result.video = np.stack(episode.video)
    if rec.on_episode is not None:
        rec.on_episode(episode.index, result)
        result.record = None  # committed: memory holds only the episodes still driven


def rollout(
    envs: gym.vector.VectorEnv,
    seeds: Sequence[int],
    *,
    policy: Policy | None,
    beta: float,
    mix_seed: int | Sequence[int] = 0,
    action_set: ActionSet | None = None,
    palette: str | None = None,
    round_index: int = 0,
    keep_frames: bool = False,
    video_episodes: int = 0,
    progress: str | None = None,
    expert_transform: Callable[[np.ndarray], np.ndarray] | None = None,
    on_episode: Callable[[int, EpisodeResult], None] | None = None,
    rule: Rule | None = None,
) -> list[EpisodeResult]:
    """Drive one episode per seed with the beta-mixed policy (or ``rule``); results in seed order.

    Args:
        envs: from ``make_vector_env``; any number of envs serves any number of seeds.
        seeds: env seed of each episode.
        policy: the learner (``None`` only with ``beta == 1``).
        beta: probability that the expert acts at a step.
        mix_seed: seeds each episode's draws (``rng``), with its env seed.
        action_set: labels stored with frames (default: the policy's).
        palette: drive every episode on this palette; None keeps the envs' own
            (one palette, or a mixture drawn per episode).
        round_index: recorded with the frames.
        keep_frames: return an ``EpisodeRecord`` per episode (for the aggregate).
        video_episodes: keep the observed frames of the first N episodes (``video``).
        progress: a tqdm description, or None for no bar.
        expert_transform: applied to the expert's actions before they are executed
            (the quantised expert); labels stay the expert's own.
        on_episode: called as ``on_episode(index, result)`` the moment episode
            ``seeds[index]`` ends (the DAgger callback commits it there); the
            result's ``record`` is dropped afterwards, so memory holds only the
            episodes still being driven. ``record`` is None where nothing was labelled.
        rule: who acts and which states are labelled (``methods.py``); default
            ``BetaMixing(beta, policy)``. A given rule decides alone: ``beta`` is then unused.
    """
    rule = rule or BetaMixing(beta, policy)
    action_set = action_set or (policy.action_set if policy is not None else ActionSet())
    if not seeds:
        return []
    mix_base = [int(mix_seed)] if np.isscalar(mix_seed) else [int(x) for x in mix_seed]
    rec = _Recording(keep_frames, video_episodes, action_set, round_index, on_episode)
    job = {"rule": rule, "mix_base": mix_base, "palette": palette, "expert_transform": expert_transform, "rec": rec}
    queue, results = list(enumerate(int(s) for s in seeds)), {}
    with _inference_threads(envs, policy if rule.needs_learner else None), _eval_mode(policy), \
            tqdm(total=len(seeds), desc=progress, unit="ep", leave=False, disable=progress is None) as bar:  # fmt: skip
        if isinstance(envs, EpisodeWorkers):
            _rollout_in_workers(envs, queue, results, job, policy, bar.update)
        else:
            drive(envs, queue, results, **job, ended=bar.update)
    return [results[i] for i in range(len(seeds))]


def drive(envs, queue, results: dict[int, EpisodeResult], rule: Rule, mix_base: list[int], palette: str | None,
          expert_transform, rec: _Recording, ended: Callable[[int], object] = lambda n: None) -> None:  # fmt: skip
    """Drive the queued ``(index, seed)`` episodes to their ends in ``envs``' slots, each result as
    ``results[index]``; ``ended(n)`` when n episodes end. ``queue`` is a list, or anything with its
    truth and ``pop(0)`` (an episode worker's feed of seeds from the main process)."""
    groups = envs.groups if isinstance(envs, EnvGroups) else [envs]
    lanes = [_Lane(_Slots(group, queue, results, mix_base, palette)) for group in groups]
    decide = (rule, rec.action_set, expert_transform, rec)
    try:
        for lane in lanes:  # the first episodes, in lane order: the same seeds to the same slots every run
            lane.begin()
        for lane in lanes:
            if lane.slots.busy:
                lane.send(*decide)
        # Each lane's forward pass runs while the lanes after it step (one lane: steps in turn).
        while any(lane.in_flight for lane in lanes):
            for lane in lanes:
                if lane.in_flight:
                    ended(lane.receive(rec))
                    if lane.slots.busy:
                        lane.send(*decide)
    except EnvWorkerDied:
        for lane in lanes:  # the other lanes too: a later close() must not wait on their steps or pipes
            _terminate(lane.envs)
        raise


def _rollout_in_workers(envs: EpisodeWorkers, queue: list[tuple[int, int]], results: dict[int, EpisodeResult],
                        job: dict, policy: Policy | None, ended: Callable[[int], object]) -> None:  # fmt: skip
    """``drive`` on ``EpisodeWorkers``: each worker drives whole episodes with the shipped ``job``
    (``drive``'s arguments); the main process commits each as it comes back."""
    device = getattr(policy, "device", None)
    if device is not None and getattr(device, "type", "cpu") != "cpu":
        raise ValueError(f"A learner on {device} cannot be shipped to env workers; make the envs with "
                         "make_vector_env(..., inference='main').")  # fmt: skip
    rule, rec = job["rule"].shipped(), job["rec"]

    def arrived(index: int, result: EpisodeResult) -> None:
        results[index] = result
        if rec.on_episode is not None:
            rec.on_episode(index, result)
            result.record = None  # committed: memory holds only the episodes still driven
        ended(1)

    # The learner is pickled in eval mode; the workers call back through their pipes, not on_episode.
    envs.run(queue, {**job, "rule": rule, "rec": replace(rec, on_episode=None)}, arrived)


class _Lane:
    """One vector env of a rollout: its slots, the state they are in, and the step it has in flight."""

    def __init__(self, slots: _Slots) -> None:
        self.slots = slots
        self.envs = slots.envs
        self.asynchronous = isinstance(self.envs, AsyncVectorEnv)
        self.in_flight = False

    def begin(self) -> None:
        self.obs, _, self.seen = self.slots.start(range(self.envs.num_envs), first=True)

    def send(self, rule: Rule, action_set: ActionSet, expert_transform, rec: _Recording) -> None:
        """Let the rule decide for every slot, keep what the episodes need, and start the step."""
        step = rule.step(self.slots.episodes, self.obs, self.seen.track_error)
        actions, agrees = _executed_actions(step, self.seen.expert_actions, action_set, expert_transform)
        wrong_way = np.abs(self.seen.track_error[:, 1]) > WRONG_WAY_HEADING
        for slot, episode in enumerate(self.slots.episodes):
            if episode is not None:
                episode.result.wrong_way_steps += int(wrong_way[slot])
                _observe(episode, self.obs[slot], self.seen.expert_actions[slot], step.expert_acts[slot],
                         step.labelled[slot], None if agrees is None else agrees[slot], rec)  # fmt: skip
        self.step, self.actions, self.in_flight = step, actions, True
        if self.asynchronous:
            with _workers_alive(self.envs):
                self.envs.step_async(actions)

    def receive(self, rec: _Recording) -> int:
        """Finish the step in flight: count it, close the episodes it ended, start the next; how many ended."""
        with _workers_alive(self.envs):
            if self.asynchronous:
                out = self.envs.step_wait()
            elif self.slots.live:  # the slots without an episode are left alone
                out = self.envs.step(self.actions, self.slots.idle)
            else:
                out = self.envs.step(self.actions)
        self.in_flight = False
        obs, reward, terminated, truncated, info = out
        seen = _Privileged.of(info)
        finished, idle_ended = _advance(self.slots.episodes, self.step, reward, terminated, truncated, info, obs, rec)
        if finished or idle_ended:
            obs, seen = _restart(self.slots, finished + idle_ended, obs, seen)
        self.obs, self.seen = obs, seen
        return len(finished)


def _advance(episodes, step: Step, reward, terminated, truncated, info, obs,
             rec: _Recording) -> tuple[list[int], list[int]]:  # fmt: skip
    """Count the step just taken in every live episode and close those it ended: their slots, and
    the idle slots whose env ended. In a vector env that steps every slot (all but
    ``LiveSyncVectorEnv``) an idle slot's env, the expert driving it on a seedless track, ends
    too when its car laps or leaves the field, and a Sync env steps no ended env again."""
    finished, idle_ended = [], []
    for slot, episode in enumerate(episodes):
        if episode is None:
            if terminated[slot] or truncated[slot]:
                idle_ended.append(slot)
            continue
        result = episode.result
        result.episode_return += float(reward[slot])
        result.length += 1
        if reward[slot] > 0:  # a new tile (each pays 1000 / tiles against the step's -0.1)
            episode.last_new_tile = result.length
        result.stalled_steps += int(result.length - episode.last_new_tile > STALL_STEPS)
        if rec.keep_frames and step.labelled[slot]:
            episode.rewards.append(float(reward[slot]))
        if terminated[slot] or truncated[slot] or (step.stop is not None and step.stop[slot]):
            _finish(episode, info, slot, bool(terminated[slot]), obs[slot], rec)
            finished.append(slot)
    return finished, idle_ended


def _restart(slots: _Slots, finished: list[int], obs: np.ndarray, seen: _Privileged):
    """Start the next episodes in the finished slots; the merged observations and privileged reads."""
    new_obs, restarted, new_seen = slots.start(finished)
    if new_obs is None:  # nothing left to start: the slots stay idle
        return obs, seen
    return np.where(restarted[:, None, None, None], new_obs, obs), seen.merged(restarted, new_seen)


def summarise(results: list[EpisodeResult]) -> dict[str, float]:
    """Mean, std and min return, lap rate, learner share, expert agreement, the share of steps
    driven the wrong way and of episodes that stalled (``FAILURES["stalled"]``)."""
    returns = np.array([r.episode_return for r in results], dtype=np.float64)
    steps = sum(r.length for r in results)
    compared = sum(r.compared_steps for r in results)
    return {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "return_min": float(returns.min()),
        "lap_rate": float(np.mean([r.lap_finished for r in results])),
        "steps": float(steps),
        "learner_fraction": sum(r.learner_steps for r in results) / max(steps, 1),
        "expert_agreement": sum(r.agreement_steps for r in results) / max(compared, 1),
        "wrong_way_fraction": sum(r.wrong_way_steps for r in results) / max(steps, 1),
        "stalled_rate": float(np.mean([FAILURES["stalled"](r) for r in results])),
    }
