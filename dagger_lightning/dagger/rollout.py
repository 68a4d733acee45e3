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
    """Outcome of one rollout episode (the contract's per-episode JSON fields and more)."""

    seed: int
    episode_return: float
    length: int
    lap_finished: bool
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
        }


def env_factory(
    palette: str,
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
    palette: str,
    max_episode_steps: int,
    render_observations: bool = True,
    render_mode: str | None = None,
    expert: ExpertConfig | None = None,
) -> gym.vector.VectorEnv:
    """``num_envs`` labelled envs; worker processes when more than one."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}.")
    fns = [env_factory(palette, max_episode_steps, render_observations, render_mode, expert)] * num_envs
    if num_envs == 1:
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED, context="spawn")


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

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, cores - envs.num_envs))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def rollout(
    envs: gym.vector.VectorEnv,
    seeds: Sequence[int],
    *,
    policy: Policy | None,
    beta: float,
    mix_seed: int | Sequence[int] = 0,
    action_set: ActionSet | None = None,
    palette: str = "normal",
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
        palette: recorded with the frames.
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
    n = envs.num_envs
    queue = list(enumerate(seeds))
    results: dict[int, EpisodeResult] = {}
    slot_episode: list[int | None] = [None] * n
    slot_rng: list[np.random.Generator | None] = [None] * n
    base = [int(mix_seed)] if np.isscalar(mix_seed) else [int(x) for x in mix_seed]
    buffers: list[dict[str, list]] = [dict() for _ in range(n)]
    bar = tqdm(
        total=len(seeds),
        desc=progress,
        unit="ep",
        leave=False,
        disable=progress is None,
    )

    def start(slots: list[int], first: bool = False) -> tuple[np.ndarray, dict]:
        # The first call resets every env, even those without an episode (fewer seeds
        # than envs): an env that was never reset refuses to step.
        mask = np.full(n, first)
        seed_list: list[int | None] = [None] * n
        for slot in slots:
            if queue:
                index, seed = queue.pop(0)
                slot_episode[slot] = index
                seed_list[slot] = int(seed)
                results[index] = EpisodeResult(int(seed), 0.0, 0, False)
                slot_rng[slot] = np.random.default_rng([*base, int(seed)])
                buffers[slot] = {"frames": [], "expert": [], "learner": [], "video": []}
                mask[slot] = True
            else:
                slot_episode[slot] = None
        if not mask.any():
            return None, None
        return envs.reset(seed=seed_list, options={"reset_mask": mask})

    with _inference_threads(envs, policy):
        obs, info = start(list(range(n)), first=True)
        expert_actions = info["expert_action"].astype(np.float32)
        while any(e is not None for e in slot_episode):
            active = np.array([e is not None for e in slot_episode])
            learner_actions = None
            if policy is not None and beta < 1.0:
                learner_actions = policy.act(obs)
            expert_acts = np.array([g.random() < beta if g is not None else True for g in slot_rng])
            actions = expert_actions.copy() if expert_transform is None else expert_transform(expert_actions)
            if learner_actions is not None:
                chosen = learner_actions.copy()
                if not action_set.predicts_pedals:
                    chosen[:, 1:] = expert_actions[:, 1:]  # cruise control: the expert's speed loop
                actions[~expert_acts] = chosen[~expert_acts]
                # One vectorised encode per step for every env: does the learner pick the expert's classes?
                agrees = (action_set.encode(learner_actions) == action_set.encode(expert_actions)).all(axis=1)
            for slot in np.flatnonzero(active):
                buf = buffers[slot]
                result = results[slot_episode[slot]]
                if keep_frames:
                    buf["frames"].append(np.array(obs[slot]))
                    buf["expert"].append(expert_actions[slot])
                    buf["learner"].append(not expert_acts[slot])
                if slot_episode[slot] < video_episodes:
                    buf["video"].append(np.array(obs[slot]))
                if learner_actions is not None:
                    result.compared_steps += 1
                    result.agreement_steps += int(agrees[slot])
                    result.learner_steps += int(not expert_acts[slot])
            obs, reward, terminated, truncated, info = envs.step(actions)
            expert_actions = info["expert_action"].astype(np.float32)
            finished = []
            for slot in np.flatnonzero(active):
                result = results[slot_episode[slot]]
                result.episode_return += float(reward[slot])
                result.length += 1
                if terminated[slot] or truncated[slot]:
                    result.lap_finished = bool(info["lap_finished"][slot])
                    buf = buffers[slot]
                    if keep_frames:
                        frames = np.stack(buf["frames"])
                        expert = np.stack(buf["expert"]).astype(np.float32)
                        labels = np.full((len(frames), 2), -1, dtype=np.int64)
                        encoded = action_set.encode(expert)
                        labels[:, : encoded.shape[1]] = encoded
                        result.record = EpisodeRecord(
                            frames=frames,
                            expert_actions=expert,
                            labels=labels,
                            learner_acted=np.array(buf["learner"], dtype=bool),
                            seed=result.seed,
                            palette=palette,
                            round=round_index,
                            episode_return=result.episode_return,
                            lap_finished=result.lap_finished,
                        )
                    if buf.get("video"):
                        result.video = np.stack(buf["video"])
                    buffers[slot] = {}
                    slot_rng[slot] = None
                    finished.append(slot)
                    bar.update(1)
                    if on_episode is not None:
                        on_episode(slot_episode[slot], result)
                        result.record = None
            if finished:
                new_obs, new_info = start(finished)
                if new_obs is not None:
                    restarted = new_info["_expert_action"] if "_expert_action" in new_info else np.ones(n, bool)
                    obs = np.where(restarted[:, None, None, None], new_obs, obs)
                    expert_actions = np.where(
                        restarted[:, None],
                        new_info["expert_action"].astype(np.float32),
                        expert_actions,
                    )
        bar.close()
    return [results[i] for i in range(len(seeds))]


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
