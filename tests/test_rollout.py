"""Rollouts: the same episodes in any vector env, and the env workers keep their cores."""

import os

import numpy as np
import pytest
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
    # Async: two groups of one worker, then of two and one (EnvGroups: stepped in turn).
    for num_envs, asynchronous in ((1, False), (3, False), (2, True), (3, True)):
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
    assert outcomes[0] == outcomes[1] == outcomes[2] == outcomes[3]
    assert {o[1] for o in outcomes[0][:4]} == {"normal", "random"}


def test_records_keep_each_steps_reward_and_the_observation_after_the_last_step():
    # What a Minari episode needs beyond the labels: T rewards and the (T + 1)-th observation.
    envs = make_vector_env(1, "normal", 30)
    try:
        (result,) = rollout(envs, [7], policy=None, beta=1.0, keep_frames=True)
        envs.reset(seed=7)
        replay = [envs.step(result.record.expert_actions[t : t + 1]) for t in range(30)]
    finally:
        envs.close()
    record = result.record
    assert len(record) == 30 and record.terminated is False  # cut by the step limit: truncated
    assert float(record.rewards.sum()) == pytest.approx(result.episode_return, abs=1e-4)
    np.testing.assert_array_equal(record.rewards, np.array([r[1][0] for r in replay], dtype=np.float32))
    np.testing.assert_array_equal(record.final_frame, replay[-1][0][0])
    assert not np.array_equal(record.final_frame, record.frames[-1])


def test_a_worker_that_dies_mid_rollout_is_one_error_not_a_hang():
    import signal

    from dagger_lightning.dagger.rollout import EnvWorkerDied

    envs = make_vector_env(2, "normal", 300)
    victim = envs.processes[1]
    # Killed when the first episode ends, while seeds remain for both workers: on a fast day a
    # timer could fire after the last step.
    killed = []

    def kill(position, result):
        if not killed:  # once: a reaped pid may be gone by the next episode's end
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(position)

    try:
        with pytest.raises(EnvWorkerDied, match=rf"^An env worker process died mid-rollout: pid {victim.pid} \(exit"):
            rollout(envs, [1, 2, 3, 4, 5, 6], policy=None, beta=1.0, on_episode=kill)
        assert killed  # the worker died while the rollout still had episodes to drive
        # Every group's workers are ended, not only the dead one's: nothing is left to wait on.
        assert not any(p.is_alive() for p in envs.processes)
    finally:
        envs.close(terminate=True)
