"""Rollouts: the same episodes in any vector env and any split of envs over workers, the env
workers keep their cores, and a worker's death or error is one clear error."""

import os
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from dagger_lightning.actions import ActionSet
from dagger_lightning.dagger.rollout import make_vector_env, rollout
from dagger_lightning.models import AttentionPolicy, FeedForwardPolicy


class ThreadRecordingPolicy:
    """Drives straight at half gas and records torch's thread count at every forward pass."""

    action_set = ActionSet()

    def __init__(self):
        self.threads = []

    def act(self, obs):
        self.threads.append(torch.get_num_threads())
        return np.tile(np.array([0.0, 0.5, 0.0], dtype=np.float32), (len(obs), 1))


class LogitBitsPolicy(AttentionPolicy):
    """A CNN with attention that steers by the low bits of its logits' sum, at half gas: any change
    in a forward pass's last bits changes the drive."""

    def _actions(self, logits):
        bits = torch.frac(logits[0].double().sum(dim=1).abs() * 1e7).numpy()
        actions = np.zeros((len(bits), 3), dtype=np.float32)
        actions[:, 0], actions[:, 1] = bits * 2 - 1, 0.5
        return actions


class FailingPolicy(ThreadRecordingPolicy):
    def act(self, obs):
        raise ValueError("this learner cannot drive")


def test_learner_inference_beside_workers_uses_the_cores_they_leave():
    cores = len(os.sched_getaffinity(0))
    before = torch.get_num_threads()
    policy = ThreadRecordingPolicy()
    envs = make_vector_env(2, "normal", 15, inference="main")
    try:
        results = rollout(envs, [3, 4, 5], policy=policy, beta=0.0)
    finally:
        envs.close()
    assert [r.length for r in results] == [15, 15, 15]
    assert set(policy.threads) == {max(1, cores - 2)}
    assert torch.get_num_threads() == before  # restored for training


def test_every_vector_env_and_split_over_workers_gives_the_same_episodes():
    # A Sync env with autoreset DISABLED refused to step a finished slot again; an idle slot is
    # now left alone (LiveSyncVectorEnv) or reset (the Async envs of the main-process path), so
    # any split of seeds over any vector env drives the same episodes.
    policy = ThreadRecordingPolicy()
    outcomes = []
    setups = (
        {"num_envs": 1, "asynchronous": False},
        {"num_envs": 3, "asynchronous": False},
        # The learner in the main process: two groups of one worker, then of two and one (EnvGroups).
        {"num_envs": 2, "inference": "main"},
        {"num_envs": 3, "inference": "main"},
        # Each worker drives whole episodes with its copy of the learner (EpisodeWorkers).
        {"num_envs": 2},
        {"num_envs": 3},
        {"num_envs": 4},  # two envs in each of two workers
        {"num_envs": 3, "workers": 3},
    )
    for setup in setups:
        envs = make_vector_env(palette=["normal", "random"], max_episode_steps=25, **setup)
        records = {}
        try:
            results = rollout(envs, [3, 4, 5, 6, 7], policy=policy, beta=0.5, mix_seed=1, keep_frames=True,
                              on_episode=lambda i, r, out=records: out.__setitem__(i, r.record))  # fmt: skip
        finally:
            envs.close()
        frames = [int(records[i].frames.astype(np.int64).sum()) for i in range(5)]
        labels = [records[i].labels.tolist() for i in range(5)]
        outcomes.append(
            [(r.seed, r.palette, r.episode_return, r.length, r.learner_steps) for r in results] + [frames, labels]
        )
        assert all(r.record is None for r in results)  # committed, then dropped: memory holds no frames
    assert all(outcome == outcomes[0] for outcome in outcomes)
    assert {o[1] for o in outcomes[0][:5]} == {"normal", "random"}
    assert 0 < sum(o[4] for o in outcomes[0][:5]) < 5 * 25  # the learner drove some steps, the expert others


def test_a_cnn_learner_drives_the_same_episodes_for_any_env_count_and_split():
    # Batched, the attention CNN's forward pass gave other last bits for a frame beside another, in
    # another row, or on 2 threads, and 4 of these 5 setups drove other episodes (2026-12-22).
    torch.manual_seed(0)
    policy = LogitBitsPolicy(input_size=48, normalize="frame")
    outcomes = []
    setups = ({"num_envs": 1}, {"num_envs": 3, "asynchronous": False}, {"num_envs": 2}, {"num_envs": 4},
              {"num_envs": 3, "workers": 3})  # fmt: skip
    for setup in setups:
        envs = make_vector_env(palette="normal", max_episode_steps=30, **setup)
        records = {}
        try:
            results = rollout(envs, [11, 12, 13], policy=policy, beta=0.0, keep_frames=True,
                              on_episode=lambda i, r, out=records: out.__setitem__(i, r.record))  # fmt: skip
        finally:
            envs.close()
        expert = [records[i].expert_actions.tolist() for i in range(3)]
        outcomes.append([(r.episode_return, r.length, r.learner_steps) for r in results] + [expert])
    assert all(outcome == outcomes[0] for outcome in outcomes)
    assert [o[2] for o in outcomes[0][:3]] == [30, 30, 30]  # the learner drove every step


def test_a_frames_logits_do_not_depend_on_the_frames_beside_it():
    torch.manual_seed(0)
    frames = np.random.default_rng(0).integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)
    for policy in (FeedForwardPolicy(input_size=48, normalize="frame"), AttentionPolicy(input_size=48)):
        alone = policy.log_probabilities(frames[:1])
        for batch, row in ((frames[:2], 0), (frames[[2, 0]], 1), (frames[[1, 2, 0]], 2)):
            beside = policy.log_probabilities(batch)
            assert all(torch.equal(a[0], b[row]) for a, b in zip(alone, beside, strict=True))


def test_a_learner_in_this_process_drives_on_one_thread():
    policy = ThreadRecordingPolicy()
    before = torch.get_num_threads()
    envs = make_vector_env(1, "normal", 10)
    try:
        rollout(envs, [3], policy=policy, beta=0.0)
    finally:
        envs.close()
    assert set(policy.threads) == {1}  # as in every env worker
    assert torch.get_num_threads() == before


def test_the_first_episodes_are_dealt_round_the_workers_a_slot_at_a_time():
    from dagger_lightning.dagger.workers import deal

    queue = [(0, 10), (1, 11)]
    assert deal(queue, [2, 2]) == [[(0, 10)], [(1, 11)]] and queue == []  # one per core, not both in one
    queue = list(range(7))
    assert deal(queue, [2, 2, 1]) == [[0, 3], [1, 4], [2]] and queue == [5, 6]  # the rest: to free slots


def test_episode_workers_keep_the_records_when_nobody_commits_them():
    envs = make_vector_env(2, "normal", 12)
    try:
        results = rollout(envs, [1, 2, 3], policy=None, beta=1.0, keep_frames=True, video_episodes=2)
    finally:
        envs.close()
    assert [len(r.record) for r in results] == [12, 12, 12]
    assert [r.video is not None for r in results] == [True, True, False]  # the first two episodes' frames
    assert [r.seed for r in results] == [1, 2, 3]


def test_a_learner_that_raises_in_a_worker_is_one_error_with_its_traceback():
    from dagger_lightning.dagger.workers import EnvWorkerFailed

    envs = make_vector_env(2, "normal", 20)
    try:
        with pytest.raises(EnvWorkerFailed, match=r"(?s)^An env worker raised while it drove an episode:.*"
                                                  r"ValueError: this learner cannot drive"):  # fmt: skip
            rollout(envs, [1, 2, 3], policy=FailingPolicy(), beta=0.0)
        assert not any(p.is_alive() for p in envs.processes)
    finally:
        envs.close()


def _unbuildable_env():
    raise RuntimeError("this env cannot be built")


def test_an_env_that_fails_to_build_in_a_worker_is_its_error_not_a_death():
    # The worker sends its traceback and ends before the first job: the main process reports
    # that traceback, whether its send of the job found the pipe broken or not.
    from dagger_lightning.dagger.workers import EnvWorkerFailed, EpisodeWorkers

    envs = EpisodeWorkers([1, 1], _unbuildable_env)
    try:
        with pytest.raises(EnvWorkerFailed, match=r"(?s)RuntimeError: this env cannot be built"):
            rollout(envs, [1, 2], policy=None, beta=1.0)
    finally:
        envs.close()


def _env_if_marked():
    if os.environ.get("DAGGER_TEST_MARK") != "set after the forkserver started":
        raise RuntimeError(f"the worker's environment lacks the mark: {os.environ.get('DAGGER_TEST_MARK')!r}")
    return CountdownEnv()


def test_workers_fork_from_the_preloaded_server_with_the_environment_of_their_start(monkeypatch):
    # Forked workers would otherwise have the forkserver's environment, from when it started.
    import multiprocessing.forkserver

    from dagger_lightning.dagger.server import worker_context
    from dagger_lightning.dagger.workers import EpisodeWorkers

    assert worker_context().get_start_method() == "forkserver"
    first = EpisodeWorkers([1], CountdownEnv)  # the forkserver runs from here on
    first.close()
    assert "dagger_lightning.dagger.preload" in multiprocessing.forkserver._forkserver._preload_modules
    monkeypatch.setenv("DAGGER_TEST_MARK", "set after the forkserver started")
    envs = EpisodeWorkers([1, 1], _env_if_marked)
    try:
        results = rollout(envs, [1, 2, 3], policy=None, beta=1.0)
    finally:
        envs.close()
    assert [r.length for r in results] == [10, 10, 10]


_STARTED_EARLY = """
import multiprocessing.forkserver, sys
from dagger_lightning.dagger.server import start_server
assert start_server()
early = sorted(m for m in ("torch", "lightning", "numpy", "gymnasium") if m in sys.modules)
server = multiprocessing.forkserver._forkserver._forkserver_pid
from dagger_lightning.dagger.rollout import env_factory
from dagger_lightning.dagger.workers import EpisodeWorkers
envs = EpisodeWorkers([1, 1], env_factory("normal", 20))
parents = [int(open(f"/proc/{p.pid}/stat").read().rsplit(")", 1)[1].split()[1]) for p in envs.processes]
envs.close()
print(early, parents == [server, server])
"""


def test_the_forkserver_starts_before_the_main_process_imports_torch_and_forks_the_workers():
    # The entry point (launch) starts it first so that its imports run beside the main process's.
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _STARTED_EARLY], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[-2] == "[] True"


def test_only_commands_that_drive_workers_start_the_forkserver_early(tmp_path):
    from dagger_lightning.launch import drives_workers

    assert drives_workers(["fit", "--config", "configs/quickstart.yaml"])
    assert drives_workers(["evaluate", "--ckpt_path", "best.ckpt"])
    assert not drives_workers(["fit", "--config", "configs/quickstart.yaml", "--print_config"])
    assert not drives_workers(["evaluate", "--help"])
    assert not drives_workers(["report", "runs/quickstart"])
    assert not drives_workers([])
    # One env runs in the main process: no worker, so no server to start. The last setting wins.
    one = tmp_path / "one.yaml"
    one.write_text("dagger:\n  num_envs: 1\n")
    assert not drives_workers(["fit", "--config", "configs/quickstart.yaml", "--dagger.num_envs", "1"])
    assert not drives_workers(["fit", "--dagger.num_envs=1", "--config", "configs/quickstart.yaml"])
    assert not drives_workers(["fit", "--config", "configs/quickstart.yaml", f"--config={one}"])
    assert not drives_workers(["fit", "-c", str(one)])
    assert drives_workers(["fit", "--config", str(one), "--dagger.num_envs", "2"])
    assert drives_workers(["fit", "--dagger.num_envs", "1", "--config", str(one), "--dagger.num_envs", "4"])
    assert not drives_workers(["evaluate", "--ckpt_path", "best.ckpt", "--num_envs", "1"])
    assert drives_workers(["evaluate", "--ckpt_path", "best.ckpt", "--num_envs", "4"])
    assert drives_workers(["fit", "--config", str(tmp_path / "missing.yaml")])  # the command says what is wrong


def test_a_learner_on_an_accelerator_is_not_shipped_to_env_workers():
    from types import SimpleNamespace

    policy = ThreadRecordingPolicy()
    policy.device = SimpleNamespace(type="cuda")
    envs = make_vector_env(2, "normal", 20)
    try:
        with pytest.raises(ValueError, match=r"^A learner on .* cannot be shipped to env workers; make the envs "
                                             r"with make_vector_env\(\.\.\., inference='main'\)\.$"):  # fmt: skip
            rollout(envs, [1], policy=policy, beta=0.0)
    finally:
        envs.close()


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


@pytest.mark.parametrize("inference", ["workers", "main"])
def test_a_worker_that_dies_mid_rollout_is_one_error_not_a_hang(inference):
    import signal

    from dagger_lightning.dagger.rollout import EnvWorkerDied

    envs = make_vector_env(2, "normal", 300, inference=inference)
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


class CountdownEnv(gym.Env):
    """A fake labelled env whose episode lasts 10 steps from a seeded reset and 3 from a seedless one."""

    observation_space = gym.spaces.Box(0, 255, (96, 96, 3), np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.left = 10 if seed is not None else 3
        return np.zeros((96, 96, 3), np.uint8), self._info()

    def step(self, action):
        self.left -= 1
        return np.zeros((96, 96, 3), np.uint8), 1.0, self.left == 0, False, self._info()

    def _info(self):
        return {"expert_action": np.zeros(3, np.float32), "track_error": np.zeros(2, np.float32),
                "tiles_left": self.left, "palette": "normal", "colour_gap": 100.0,
                "lap_finished": self.left == 0}  # fmt: skip


def test_an_idle_slot_whose_env_ends_is_reset_while_the_others_drive_on():
    # One episode in two slots: the idle one (reset without a seed) ends after 3 steps, as an
    # expert-driven car that laps a seedless track early would; a Sync env refuses to step it again.
    envs = SyncVectorEnv([CountdownEnv, CountdownEnv], autoreset_mode=AutoresetMode.DISABLED)
    try:
        (result,) = rollout(envs, [5], policy=None, beta=1.0)
    finally:
        envs.close()
    assert result.length == 10 and result.episode_return == 10.0 and result.lap_finished


class CountingEnv(CountdownEnv):
    """CountdownEnv that counts the steps and resets each instance gets."""

    def __init__(self):
        self.steps = self.resets = 0

    def reset(self, seed=None, options=None):
        self.resets += 1
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self.steps += 1
        return super().step(action)


def test_a_live_sync_env_never_steps_or_resets_a_slot_without_an_episode():
    from dagger_lightning.dagger.workers import LiveSyncVectorEnv

    envs = LiveSyncVectorEnv([CountingEnv] * 3)
    try:
        results = rollout(envs, [5, 6], policy=None, beta=1.0)
        assert [r.length for r in results] == [10, 10] and all(r.lap_finished for r in results)
        # Two episodes in three slots: the third env is never touched, and the two that drove
        # are not reset again after their episodes end (nothing is left to start in them).
        assert [(e.resets, e.steps) for e in envs.envs] == [(1, 10), (1, 10), (0, 0)]
        results = rollout(envs, [7, 8, 9, 10], policy=None, beta=1.0)  # the next rollout: every slot, one twice
        assert [r.length for r in results] == [10] * 4
        assert sum(e.steps for e in envs.envs) == 20 + 40 and [e.resets for e in envs.envs] == [3, 2, 1]
        # After the rollout a caller's own reset and step reach each env, and an ended env that
        # was not reset is refused, as a SyncVectorEnv refuses it.
        envs.reset(seed=[1, None, None], options={"reset_mask": np.array([True, False, False])})
        with pytest.raises(AssertionError, match="slot 1's episode ended and it was not reset"):
            envs.step(np.zeros((3, 3), np.float32))
    finally:
        envs.close()


class ScriptedEnv(CountdownEnv):
    """100 steps on a track of 100 tiles: a new tile (reward 3) on each of the first 20, then -0.1
    a step; the car points against the road (heading error pi) in states 40-69."""

    def reset(self, seed=None, options=None):
        self.t, self.left = 0, 100
        return np.zeros((96, 96, 3), np.uint8), self._scripted()

    def step(self, action):
        self.t += 1
        return np.zeros((96, 96, 3), np.uint8), 3.0 if self.t <= 20 else -0.1, self.t == 100, False, self._scripted()

    def _scripted(self):
        info = {**self._info(), "lap_finished": False, "tiles_left": 100 - min(self.t, 20)}
        info["track_error"] = np.array([0.0, np.pi if 40 <= self.t < 70 else 0.1], np.float32)
        return info


def test_stalled_and_wrong_way_steps_are_counted_per_episode():
    from dagger_lightning.dagger.rollout import STALL_STEPS
    from dagger_lightning.evaluation.evaluate import failures

    envs = SyncVectorEnv([ScriptedEnv], autoreset_mode=AutoresetMode.DISABLED)
    try:
        (result,) = rollout(envs, [5], policy=None, beta=1.0)
    finally:
        envs.close()
    # The last new tile came with step 20; every step after step 20 + STALL_STEPS is a stalled one.
    assert result.length == 100 and result.stalled_steps == 100 - 20 - STALL_STEPS
    assert result.wrong_way_steps == 30 and result.as_json()["wrong_way_steps"] == 30
    assert result.tiles_left == 80  # one tile a rewarded step, out of 100
    fail = failures([result, replace(result, stalled_steps=0, wrong_way_steps=0, episode_return=900.0)])
    assert fail["stalled"] == 0 and fail["wrong_way"] == 0  # 30 of each: under the 50 an episode needs
    fail = failures([replace(result, wrong_way_steps=60), replace(result, episode_return=900.0, wrong_way_steps=0)])
    assert fail["wrong_way"] == 1 and fail["mean_return_not_wrong_way"] == 900.0
    # Short of a lap by a few tiles is its own kind; a lap, or most of the track left, is not.
    short = [replace(result, tiles_left=t, lap_finished=lap) for t, lap in ((3, False), (3, True), (80, False))]
    assert failures(short)["missed_tiles"] == 1


class TurnedRound(gym.Wrapper):
    """CarRacing whose car starts on the first tile facing back along the track."""

    def reset(self, **kwargs):
        from gymnasium.envs.box2d.car_dynamics import Car

        obs, info = self.env.reset(**kwargs)
        race = self.env.unwrapped
        race.car.destroy()
        _, beta, x, y = race.track[0]
        race.car = Car(race.world, beta + np.pi, x, y)
        return obs, info


def test_a_car_that_starts_facing_back_along_the_road_counts_wrong_way_steps():
    from dagger_lightning.dagger.rollout import ExpertLabels
    from dagger_lightning.dagger.workers import LiveSyncVectorEnv
    from dagger_lightning.envs import make_env

    counts = []
    for wrap in (lambda env: env, TurnedRound):
        envs = LiveSyncVectorEnv([lambda wrap=wrap: ExpertLabels(wrap(make_env("normal", max_episode_steps=150)))])
        try:
            (result,) = rollout(envs, [1000], policy=None, beta=1.0)
        finally:
            envs.close()
        counts.append((result.wrong_way_steps, result.tiles_left))
    # The expert drives the track its way; turned round, it points against the road until it has
    # turned. 150 steps cover part of a lap, so tiles are left either way.
    assert counts[0][0] == 0 and 0 < counts[1][0] < 150
    assert 0 < counts[0][1] < counts[1][1]
