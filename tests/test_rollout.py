"""Rollouts leave the env workers their cores."""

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
