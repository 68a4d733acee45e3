"""Rollouts of the beta-mixed policy pi = beta * expert + (1 - beta) * learner.

Each step a Bernoulli(beta) draw decides who acts; the expert labels every
visited state either way. The draws of an episode come from its own generator,
seeded by ``(mix_seed, env seed)``, so an episode is the same whichever env slot
drives it and whichever other episodes run beside it (a resumed round collects
only its missing episodes and gets exactly the ones a run without the crash would).
Envs run in worker processes (gymnasium's ``AsyncVectorEnv``) when
``num_envs > 1``; the expert is computed in the worker, next to the simulator
state it reads (``ExpertLabels``), and the learner's forward pass runs batched
in the main process.

A policy is anything with ``act(frames) -> actions`` (uint8 ``[B, 96, 96, 3]`` ->
float32 ``[B, 3]``) and an ``action_set``; nothing here knows the models.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Protocol

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
from tqdm.auto import tqdm

from dagger_lightning.actions import ActionSet
from dagger_lightning.data.store import EpisodeRecord
from dagger_lightning.envs import make_env
from dagger_lightning.experts import ExpertConfig, PIDExpert


class Policy(Protocol):
    action_set: ActionSet

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class ExpertLabels(gym.Wrapper):
    """Adds ``info["expert_action"]`` (the expert's action for the new state) to reset and step."""

    def __init__(self, env: gym.Env, expert: PIDExpert | None = None) -> None:
        super().__init__(env)
        self.expert = expert or PIDExpert()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info["expert_action"] = self.expert(self.env)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["expert_action"] = self.expert(self.env)
        info["lap_finished"] = bool(info.get("lap_finished", False))
        return obs, reward, terminated, truncated, info


@dataclass
class EpisodeResult:
    """Outcome of one rollout episode (the contract's per-episode JSON fields and more).

    Attributes:
        palette: the palette the episode was driven on (a mixture draws it per episode).
        colour_gap: the largest per-channel difference between road and background,
            0..255; below ``AMBIGUOUS_GAP`` the road is hard to see even for a person.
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


def make_vector_env(
    num_envs: int,
    palette: str | Sequence[str],
    max_episode_steps: int,
    render_observations: bool = True,
    render_mode: str | None = None,
    expert: ExpertConfig | None = None,
    asynchronous: bool | None = None,
) -> gym.vector.VectorEnv:
    """``num_envs`` labelled envs: worker processes (``asynchronous``, the default for more
    than one) or all in this process."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}.")
    fns = [env_factory(palette, max_episode_steps, render_observations, render_mode, expert)] * num_envs
    if not (num_envs > 1 if asynchronous is None else asynchronous):
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED, context="spawn")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, not the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def default_num_envs(num_envs: int | None) -> int:
    """``num_envs`` if given, else one env worker per available core."""
    return available_cores() if num_envs is None else num_envs


@contextmanager
def _inference_threads(envs: gym.vector.VectorEnv, policy: Policy | None):
    """Leave a core to each env worker while the learner's forward pass runs here.

    torch's intra-op pool takes every core by default; beside ``num_envs`` busy
    worker processes that oversubscribes them (2 cores, 2 workers, feed-forward
    policy: 206 steps/s with 2 threads, 256 with 1). The count is restored after.
    """
    if policy is None or not isinstance(envs, AsyncVectorEnv):
        yield
        return
    import torch  # only the learner's process gets here, and it has torch already

    cores = available_cores()
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, cores - envs.num_envs))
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
        self.frames: list[np.ndarray] = []
        self.expert: list[np.ndarray] = []
        self.learner: list[bool] = []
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
    """The vector env's slots: which episode each drives, and the queue of seeds still to start."""

    def __init__(self, envs: gym.vector.VectorEnv, seeds: Sequence[int], mix_base: list[int], palette: str | None):
        self.envs = envs
        self.queue = list(enumerate(int(s) for s in seeds))
        self.episodes: list[_Episode | None] = [None] * envs.num_envs
        self.mix_base = mix_base
        self.options = {} if palette is None else {"palette": palette}
        self.results: dict[int, EpisodeResult] = {}

    @property
    def busy(self) -> bool:
        return any(e is not None for e in self.episodes)

    def start(self, slots: Sequence[int], first: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start the next queued episodes in ``slots``: the new obs, the reset mask, the expert's actions.

        Slots left without an episode are reset too (seedless): a finished env is
        never stepped again without a reset, which Sync envs with autoreset
        DISABLED refuse. The first call resets every env for the same reason.
        """
        n = self.envs.num_envs
        mask = np.full(n, first)
        seeds: list[int | None] = [None] * n
        for slot in slots:
            mask[slot] = True
            self.episodes[slot] = None
            if self.queue:
                index, seeds[slot] = self.queue.pop(0)
                self.episodes[slot] = _Episode(index, seeds[slot], self.mix_base)
        obs, info = self.envs.reset(seed=seeds, options={**self.options, "reset_mask": mask})
        for slot in slots:
            episode = self.episodes[slot]
            if episode is not None:
                episode.result.palette = str(info["palette"][slot])
                episode.result.colour_gap = float(info["colour_gap"][slot])
                self.results[episode.index] = episode.result
        return obs, mask, info["expert_action"].astype(np.float32)


def _mixed_actions(
    slots: _Slots,
    obs: np.ndarray,
    expert_actions: np.ndarray,
    policy: Policy | None,
    beta: float,
    action_set: ActionSet,
    expert_transform: Callable[[np.ndarray], np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One step of pi = beta * expert + (1 - beta) * learner for every slot.

    Returns the actions to execute, who acted (True = expert) and, where the
    learner ran, whether it picked the expert's classes.
    """
    expert_acts = np.array([e.rng.random() < beta if e is not None else True for e in slots.episodes])
    actions = expert_actions.copy() if expert_transform is None else expert_transform(expert_actions)
    if policy is None or beta >= 1.0:
        return actions, expert_acts, None
    learner_actions = policy.act(obs)
    chosen = learner_actions.copy()
    if not action_set.predicts_pedals:
        chosen[:, 1:] = expert_actions[:, 1:]  # cruise control: the expert's speed loop
    actions[~expert_acts] = chosen[~expert_acts]
    # One vectorised encode per step for every env: does the learner pick the expert's classes?
    agrees = (action_set.encode(learner_actions) == action_set.encode(expert_actions)).all(axis=1)
    return actions, expert_acts, agrees


def _observe(
    episode: _Episode, obs: np.ndarray, expert_action: np.ndarray, expert_acted: bool, agrees, rec: _Recording
) -> None:
    """Keep what the episode needs of the state it is in, before the step."""
    if rec.keep_frames:
        episode.frames.append(np.array(obs))
        episode.expert.append(expert_action)
        episode.learner.append(not expert_acted)
    if episode.index < rec.video_episodes:
        episode.video.append(np.array(obs))
    if agrees is not None:
        episode.result.compared_steps += 1
        episode.result.agreement_steps += int(agrees)
        episode.result.learner_steps += int(not expert_acted)


def _finish(episode: _Episode, lap_finished: bool, rec: _Recording) -> None:
    """Close an episode: complete its result, with its labelled record and video if kept."""
    result = episode.result
    result.lap_finished = lap_finished
    if rec.keep_frames:
        result.record = EpisodeRecord.labelled(
            frames=np.stack(episode.frames),
            expert_actions=np.stack(episode.expert).astype(np.float32),
            labels=rec.action_set.encode(np.stack(episode.expert)),
            learner_acted=np.array(episode.learner, dtype=bool),
            seed=result.seed,
            palette=result.palette,
            round=rec.round_index,
            episode_return=result.episode_return,
            lap_finished=lap_finished,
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
) -> list[EpisodeResult]:
    """Drive one episode per seed with the beta-mixed policy; results in seed order.

    Args:
        envs: from ``make_vector_env``; any number of envs serves any number of seeds.
        seeds: env seed of each episode.
        policy: the learner (``None`` only with ``beta == 1``).
        beta: probability that the expert acts at a step.
        mix_seed: seeds the per-step Bernoulli draws, with each episode's env seed.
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
            episodes still being driven.
    """
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}.")
    if policy is None and beta < 1.0:
        raise ValueError("A learner policy is needed when beta < 1.")
    action_set = action_set or (policy.action_set if policy is not None else ActionSet())
    if not seeds:
        return []
    mix_base = [int(mix_seed)] if np.isscalar(mix_seed) else [int(x) for x in mix_seed]
    slots = _Slots(envs, seeds, mix_base, palette)
    rec = _Recording(keep_frames, video_episodes, action_set, round_index, on_episode)
    with _inference_threads(envs, policy), tqdm(total=len(seeds), desc=progress, unit="ep", leave=False,
                                                   disable=progress is None) as bar:  # fmt: skip
        obs, _, expert_actions = slots.start(range(envs.num_envs), first=True)
        while slots.busy:
            actions, expert_acts, agrees = _mixed_actions(
                slots, obs, expert_actions, policy, beta, action_set, expert_transform
            )
            for slot, episode in enumerate(slots.episodes):
                if episode is not None:
                    _observe(episode, obs[slot], expert_actions[slot], expert_acts[slot],
                             None if agrees is None else agrees[slot], rec)  # fmt: skip
            obs, reward, terminated, truncated, info = envs.step(actions)
            expert_actions = info["expert_action"].astype(np.float32)
            finished = []
            for slot, episode in enumerate(slots.episodes):
                if episode is None:
                    continue
                episode.result.episode_return += float(reward[slot])
                episode.result.length += 1
                if terminated[slot] or truncated[slot]:
                    _finish(episode, bool(info["lap_finished"][slot]), rec)
                    finished.append(slot)
                    bar.update(1)
            if finished:
                obs, expert_actions = _restart(slots, finished, obs, expert_actions)
    return [slots.results[i] for i in range(len(seeds))]


def _restart(slots: _Slots, finished: list[int], obs: np.ndarray, expert_actions: np.ndarray):
    """Start the next episodes in the finished slots; the merged observations and expert actions."""
    new_obs, restarted, new_expert = slots.start(finished)
    obs = np.where(restarted[:, None, None, None], new_obs, obs)
    expert_actions = np.where(restarted[:, None], new_expert, expert_actions)
    return obs, expert_actions


def summarise(results: list[EpisodeResult]) -> dict[str, float]:
    """Mean, std and min return, lap rate, learner share and expert agreement."""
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
    }
