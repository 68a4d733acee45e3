"""Rollouts: the same episodes in any vector env, and the env workers keep their cores."""

import os

import numpy as np
import torch

from dagger_lightning.actions import ActionSet
from dagger_lightning.dagger.rollout import make_vector_env, rollout


class ThreadRecordingPolicy:
    """Drives straight at half gas and records torch's thread count at every forward pass."""

    action_set = ActionSet()

    def __init__(self):
        self.threads = []

    def act(self, obs):
        self.threads.append(torch.get_num_threads())
        return np.tile(np.array([0.0, 0.5, 0.0], dtype=np.float32), (len(obs), 1))


def test_learner_inference_beside_workers_uses_the_cores_they_leave():
    cores = len(os.sched_getaffinity(0))
    before = torch.get_num_threads()
    policy = ThreadRecordingPolicy()
    envs = make_vector_env(2, "normal", 15)
    try:
        results = rollout(envs, [3, 4, 5], policy=policy, beta=0.0)
    finally:
        envs.close()
    assert [r.length for r in results] == [15, 15, 15]
    assert set(policy.threads) == {max(1, cores - 2)}
    assert torch.get_num_threads() == before  # restored for training


def test_sync_and_async_vector_envs_with_several_envs_give_the_same_episodes():
    # A Sync env with autoreset DISABLED refused to step a finished slot again; an idle
    # slot is now reset, so any split of seeds over any vector env drives the same episodes.
    policy = ThreadRecordingPolicy()
    outcomes = []
    for num_envs, asynchronous in ((1, False), (3, False), (2, True)):
        envs = make_vector_env(num_envs, ["normal", "random"], 25, asynchronous=asynchronous)
        records = {}
        try:
            results = rollout(envs, [3, 4, 5, 6], policy=policy, beta=0.5, mix_seed=1, keep_frames=True,
                              on_episode=lambda i, r, out=records: out.__setitem__(i, r.record))  # fmt: skip
        finally:
            envs.close()
        frames = [int(records[i].frames.astype(np.int64).sum()) for i in range(4)]
        labels = [records[i].labels.tolist() for i in range(4)]
        outcomes.append(
            [(r.seed, r.palette, r.episode_return, r.length, r.learner_steps) for r in results] + [frames, labels]
        )
    assert outcomes[0] == outcomes[1] == outcomes[2]
    assert {o[1] for o in outcomes[0][:4]} == {"normal", "random"}
