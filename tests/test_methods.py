"""The DAgger family's rules on the real CarRacing: each labels exactly what its rule says."""

import io

import numpy as np
import pytest
import torch

from dagger_lightning.actions import ActionSet
from dagger_lightning.dagger.methods import (
    METHODS,
    BetaMixing,
    DoubtGate,
    EnsembleDAgger,
    ForwardTraining,
    HumanGate,
    Perturbed,
    SegmentedDriving,
    SegmentedPolicy,
    SMILe,
    StochasticMixture,
    make_method,
)
from dagger_lightning.dagger.rollout import env_factory, make_vector_env, rollout
from dagger_lightning.data import AggregateStore
from dagger_lightning.models import FeedForwardPolicy

STEERING_ONLY = ActionSet("steering-only", 20)


class Weaving:
    """Steers by the green of the frame's left half against its right: a deterministic, imperfect driver."""

    action_set = STEERING_ONLY

    def act(self, obs):
        green = obs[:, 60:80, :, 1].astype(np.float64)
        steer = np.tanh((green[:, :, :48].mean(axis=(1, 2)) - green[:, :, 48:].mean(axis=(1, 2))) / 20.0)
        return np.stack([steer, np.zeros_like(steer), np.zeros_like(steer)], 1).astype(np.float32)


class HardLeft:
    action_set = STEERING_ONLY

    def act(self, obs):
        return np.tile(np.array([-1.0, 0.0, 0.0], dtype=np.float32), (len(obs), 1))


def _records(envs, seeds, **kwargs):
    records, results = {}, None
    try:
        results = rollout(envs, seeds, keep_frames=True, on_episode=lambda i, r: records.__setitem__(i, r.record),
                          **kwargs)  # fmt: skip
    finally:
        envs.close()
    return results, records


def test_dagger_rule_is_the_papers_beta_mixing_step_by_step():
    # The reference: one env driven by hand, a Bernoulli(beta) draw per step from the
    # episode's own generator, the expert's pedals under the learner's steering.
    policy, beta, mix, seeds, steps = Weaving(), 0.5, (3, 1, 0), [11, 12], 60
    reference = []
    for seed in seeds:
        env = env_factory("normal", steps)()
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng([*mix, seed])
        frames, labels, learner, total = [], [], [], 0.0
        for _ in range(steps):
            expert = info["expert_action"].astype(np.float32)
            expert_acts = rng.random() < beta
            frames.append(obs.copy())
            labels.append(STEERING_ONLY.encode(expert[None])[0])
            learner.append(not expert_acts)
            action = expert if expert_acts else np.array([policy.act(obs[None])[0, 0], *expert[1:]], np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            if terminated or truncated:
                break
        env.close()
        reference.append((total, np.stack(frames), np.array(labels), np.array(learner)))
    results, records = _records(make_vector_env(2, "normal", steps), seeds, policy=policy, beta=beta, mix_seed=mix)
    for i, (total, frames, labels, learner) in enumerate(reference):
        assert results[i].episode_return == pytest.approx(total, abs=1e-9)
        assert np.array_equal(records[i].frames, frames)
        assert np.array_equal(records[i].labels[:, :1], labels)
        assert np.array_equal(records[i].learner_acted, learner)
        assert np.array_equal(records[i].steps, np.arange(len(frames)))
        assert results[i].expert_steps == int((~learner).sum())


def test_perturbation_bursts_add_one_offset_to_whoever_drives_and_label_as_the_rule_does():
    # The reference by hand: the rule's Bernoulli draw, then the burst's draws, from the
    # episode's own generator; the offset clipped onto the steering of whoever acts.
    policy, beta, mix, seeds, steps = Weaving(), 0.5, (4, 2, 0), [21, 22], 120
    rate, length, scale = 0.05, 6, 1.0
    reference = []
    for seed in seeds:
        env = env_factory("normal", steps)()
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng([*mix, seed])
        frames, learner, total, left, value, moved = [], [], 0.0, 0, 0.0, 0
        for _ in range(steps):
            expert = info["expert_action"].astype(np.float32)
            expert_acts = rng.random() < beta
            if left == 0 and rng.random() < rate:
                left, value = length, rng.uniform(-scale, scale)
            offset = value if left else 0.0
            left = max(left - 1, 0)
            moved += offset != 0
            frames.append(obs.copy())
            learner.append(not expert_acts)
            action = expert if expert_acts else np.array([policy.act(obs[None])[0, 0], *expert[1:]], np.float32)
            action = np.array([np.clip(action[0] + np.float32(offset), -1, 1), *action[1:]], np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            if terminated or truncated:
                break
        env.close()
        reference.append((total, np.stack(frames), np.array(learner), moved))
    rule = Perturbed(BetaMixing(beta, policy), rate, length, scale)
    for num_envs in (1, 2):  # in this process, then shipped to a worker per env
        results, records = _records(make_vector_env(num_envs, "normal", steps), seeds, policy=policy, beta=beta,
                                    mix_seed=mix, rule=rule)  # fmt: skip
        for i, (total, frames, learner, moved) in enumerate(reference):
            assert results[i].episode_return == pytest.approx(total, abs=1e-9)
            assert np.array_equal(records[i].frames, frames)  # every state labelled, bursts included
            assert np.array_equal(records[i].learner_acted, learner)
            assert results[i].perturbed_steps == moved > 0
            assert results[i].expert_steps + results[i].learner_steps == len(frames)


def test_perturbation_ships_no_learner_the_rule_does_not_need_and_refuses_bad_settings():
    policy = Weaving()
    shipped = Perturbed(BetaMixing(1.0, policy), 0.01, 5, 0.5).shipped()
    assert isinstance(shipped, Perturbed) and shipped.rule.policy is None and not shipped.needs_learner
    assert Perturbed(BetaMixing(0.3, policy), 0.01, 5, 0.5).shipped().rule.policy is policy
    for rate, steps, scale in ((0.0, 5, 0.5), (1.0, 5, 0.5), (0.01, 0, 0.5), (0.01, 5, 0.0), (0.01, 5, 2.5)):
        with pytest.raises(ValueError, match=rf"got {rate}, {steps} and {scale}\."):
            Perturbed(BetaMixing(1.0, None), rate, steps, scale)


class RecordingHumanGate(HumanGate):
    def __init__(self, *args):
        super().__init__(*args)
        self.log = []

    def step(self, episodes, obs, track_error):
        out = super().step(episodes, obs, track_error)
        self.log.append((track_error[0].copy(), bool(out.expert_acts[0])))
        return out


def test_hg_dagger_labels_only_the_takeover_steps_and_hands_back_when_safe():
    gate = RecordingHumanGate(HardLeft(), 2.0, 0.4)
    results, records = _records(make_vector_env(1, "normal", 250), [5], policy=HardLeft(), beta=0.0, rule=gate)
    takeover = np.array([t for _, t in gate.log])
    # The hysteresis recomputed from the track errors the gate saw.
    held, expected = False, []
    for (cross, heading), _ in gate.log:
        held = (held and not (abs(cross) < 1.0 and abs(heading) < 0.2)) or abs(cross) > 2.0 or abs(heading) > 0.4
        expected.append(held)
    assert takeover.tolist() == expected
    assert takeover.any() and not takeover.all()
    assert (np.diff(takeover.astype(int)) == -1).any(), "the learner never got the wheel back"
    record = records[0]
    assert np.array_equal(record.steps, np.flatnonzero(takeover))
    assert not record.learner_acted.any()
    assert results[0].labelled_steps == results[0].expert_steps == int(takeover.sum())


class RecordingDoubtGate(DoubtGate):
    def __init__(self, *args):
        super().__init__(*args)
        self.doubts = []

    def step(self, episodes, obs, track_error):
        self.doubts.append(float(self.policy.act_with_doubt(obs)[1][0]))
        return super().step(episodes, obs, track_error)


def test_ensemble_dagger_labels_only_where_the_heads_disagree(tmp_path):
    torch.manual_seed(0)
    policy = FeedForwardPolicy(action_mode="steering-only", steering_buckets=20, input_size=32, ensemble=3).eval()
    # The threshold from a target rate, calibrated on an expert episode stored as the aggregate.
    _, expert_records = _records(make_vector_env(1, "normal", 80), [9], policy=None, beta=1.0,
                                 action_set=policy.action_set)  # fmt: skip
    store = AggregateStore(tmp_path / "data")
    store.append([expert_records[0]], 0)
    method = EnsembleDAgger(threshold=None, rate=0.25, seed=0)
    rule = method.rule(1, 0.0, policy, store)
    doubts = policy.act_with_doubt(expert_records[0].frames)[1]
    assert np.mean(doubts > rule.threshold) == pytest.approx(0.25, abs=0.02)
    assert method.state_dict()["thresholds"] == {"1": rule.threshold}
    assert method.round_metrics(1) == {"ensemble_threshold": rule.threshold}
    # The round's own episodes (kept from before a crash, or a faster rank's) never move its threshold.
    store.append([expert_records[0]], 1)
    assert method.rule(1, 0.0, policy, store).threshold == rule.threshold

    gate = RecordingDoubtGate(policy, rule.threshold)
    results, records = _records(make_vector_env(1, "normal", 80), [10], policy=policy, beta=0.0, rule=gate)
    gated = np.array(gate.doubts) > rule.threshold
    assert gated.any() and not gated.all()
    assert np.array_equal(records[0].steps, np.flatnonzero(gated))
    assert results[0].expert_steps == int(gated.sum())


def test_ensemble_dagger_refuses_a_one_head_policy():
    with pytest.raises(ValueError, match="--model.ensemble"):
        make_method("ensemble-dagger").check(FeedForwardPolicy(input_size=32))


class Constant:
    action_set = STEERING_ONLY

    def __init__(self, steer):
        self.steer = steer

    def act(self, obs):
        return np.tile(np.array([self.steer, 0.0, 0.0], dtype=np.float32), (len(obs), 1))


class _Episode:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.state = {}


def test_smile_mixes_the_expert_and_past_learners_with_geometric_weights():
    smile = SMILe(alpha=0.5)
    assert smile.weights(1).tolist() == [0.5, 0.5]
    # Expert, then oldest ... newest: each round's learner takes its share from the expert's.
    assert smile.weights(3).tolist() == [0.125, 0.5, 0.25, 0.125]
    assert smile.weights(6).sum() == pytest.approx(1.0)
    rule = StochasticMixture([Constant(-0.5), Constant(0.5)], smile.weights(2))
    picks = []
    for _ in range(2000):
        step = rule.step([_Episode(len(picks))], np.zeros((1, 96, 96, 3), np.uint8), np.zeros((1, 2)))
        picks.append(0 if step.expert_acts[0] else (1 if step.learner_actions[0, 0] < 0 else 2))
    assert np.bincount(picks, minlength=3) / len(picks) == pytest.approx([0.25, 0.5, 0.25], abs=0.04)


def test_smile_keeps_a_snapshot_per_round_and_survives_a_state_round_trip():
    torch.manual_seed(0)
    policy = FeedForwardPolicy(input_size=32)
    smile = SMILe(alpha=0.5)
    smile.rule(1, 0.0, policy)
    with torch.no_grad():
        next(policy.parameters()).add_(1.0)  # round 1's training
    rule = smile.rule(2, 0.0, policy)
    assert len(rule.policies) == 2 and rule.policies[-1] is policy
    first = next(rule.policies[0].parameters())
    assert not torch.equal(first, next(policy.parameters()))
    buffer = io.BytesIO()  # through a checkpoint's serialisation, as a resume reads it
    torch.save(smile.state_dict(), buffer)
    buffer.seek(0)
    restored = SMILe(alpha=0.5)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    again = restored.rule(2, 0.0, policy)
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 255, (3, 96, 96, 3), dtype=np.uint8))
    with torch.no_grad():
        logits = [p.eval()(frames)[0] for p in (again.policies[0], rule.policies[0], policy)]
    assert torch.equal(logits[0], logits[1])  # round 1's learner, restored
    assert not torch.equal(logits[0], logits[2])  # not the current one


def test_every_round_with_beta_one_is_the_experts_demonstration():
    for name in METHODS:
        rule = make_method(name).rule(0, 1.0, None)
        step = rule.step([_Episode(0)], np.zeros((1, 96, 96, 3), np.uint8), np.zeros((1, 2)))
        assert step.expert_acts.all() and step.labelled.all() and step.learner_actions is None


def test_unknown_method_is_refused_with_the_valid_names():
    with pytest.raises(
        ValueError,
        match="Unknown dagger.method 'q-dagger'; valid: dagger, hg-dagger, ensemble-dagger, smile, forward-training",
    ):
        make_method("q-dagger")


def test_an_ensemble_trains_every_head_and_acts_on_their_mean():
    torch.manual_seed(0)
    policy = FeedForwardPolicy(action_mode="steering-only", steering_buckets=20, input_size=32, ensemble=3)
    batch = {"frames": torch.randint(0, 255, (8, 96, 96, 3), dtype=torch.uint8),
             "labels": torch.randint(0, 20, (8, 1))}  # fmt: skip
    loss = policy.model_step(batch, "train")
    loss.backward()
    heads = [policy.head, *policy.ensemble_heads]
    assert torch.isfinite(loss) and all(h[-1].weight.grad.abs().sum() > 0 for h in heads)
    assert not torch.equal(heads[0][-1].weight, heads[1][-1].weight)  # each head its own init
    frames = batch["frames"].numpy()
    actions, doubt = policy.act_with_doubt(frames)
    assert np.array_equal(actions, policy.act(frames)) and doubt.shape == (8,) and (doubt > 0).all()


class Counting(Constant):
    def __init__(self, steer):
        super().__init__(steer)
        self.calls = 0
        self.training = False

    def act(self, obs):
        self.calls += len(obs)
        return super().act(obs)

    def train(self, mode=True):
        self.training = mode


def test_forward_training_drives_the_learnt_segments_and_labels_only_the_next_one():
    # Round 2 of forward training with 30-step segments: segment 0's network steers -0.3,
    # segment 1's +0.3, the expert drives segment 2 and labels it, and the episode ends there.
    nets = [Counting(-0.3), Counting(0.3), Counting(0.0)]
    policy = SegmentedPolicy(nets, 30)
    results, records = _records(make_vector_env(1, "normal", 200), [21], policy=policy, beta=0.0,
                                rule=SegmentedDriving(policy, 2))  # fmt: skip
    env = env_factory("normal", 200)()
    obs, info = env.reset(seed=21)
    frames, total = [], 0.0
    for t in range(90):
        expert = info["expert_action"].astype(np.float32)
        action = expert if t >= 60 else np.array([-0.3 if t < 30 else 0.3, *expert[1:]], np.float32)
        if t >= 60:
            frames.append(obs.copy())
        obs, reward, *_, info = env.step(action)
        total += reward
    env.close()
    assert results[0].length == 90 and results[0].episode_return == pytest.approx(total, abs=1e-9)
    assert np.array_equal(records[0].steps, np.arange(60, 90))
    assert np.array_equal(records[0].frames, np.stack(frames)) and not records[0].learner_acted.any()
    assert records[0].length == 90 and not records[0].terminated
    # Each network ran at its own steps only (the last also beside the expert, for the agreement).
    assert [n.calls for n in nets] == [30, 30, 30]
    assert results[0].learner_steps == 60 and results[0].expert_steps == 30


def test_forward_training_freezes_one_network_per_round_and_survives_a_state_round_trip():
    torch.manual_seed(0)
    policy = FeedForwardPolicy(input_size=32)
    method = ForwardTraining(rounds=4, max_episode_steps=1000)
    assert method.segment_length == 250
    assert make_method("forward-training", rounds=3, max_episode_steps=100).segment_length == 34
    with pytest.raises(ValueError, match="at least 2 rounds"):
        ForwardTraining(rounds=1, max_episode_steps=1000)
    frames = np.random.default_rng(0).integers(0, 255, (2, 96, 96, 3), dtype=np.uint8)
    before = policy.act(frames)
    rule = method.rule(1, 0.0, policy)  # segment 0's network is frozen as round 1 starts
    assert isinstance(rule, SegmentedDriving) and rule.segment == 1
    with torch.no_grad():
        for p in policy.parameters():  # round 1's training
            p.add_(torch.randn_like(p))
    after = policy.act(frames)
    assert not np.array_equal(before, after)
    learner = method.learner(policy)
    assert len(learner.segments) == 2 and learner.segments[-1] is policy
    assert np.array_equal(learner.act_at(frames, np.array([0, 249])), before)
    assert np.array_equal(learner.act_at(frames, np.array([250, 999])), after)
    buffer = io.BytesIO()
    torch.save(method.state_dict(), buffer)
    buffer.seek(0)
    restored = ForwardTraining(rounds=4, max_episode_steps=1000)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert np.array_equal(restored.learner(policy).act_at(frames, np.array([0, 1])), before)
    with pytest.raises(TypeError, match="act_at"):
        learner.act(frames)
    # A resume with other segments, or under another method's state, is refused in one sentence.
    with pytest.raises(ValueError, match="segments of 250 steps, but .* now make them 334"):
        ForwardTraining(rounds=3, max_episode_steps=1000).load_state_dict(method.state_dict())
    with pytest.raises(ValueError, match="not trained with --dagger.method forward-training"):
        ForwardTraining(rounds=4, max_episode_steps=1000).load_state_dict({"thresholds": {}})
    with pytest.raises(ValueError, match="each segment starting inside the episode"):
        ForwardTraining(rounds=30, max_episode_steps=100)  # segments of 4 steps: the 26th would start at 100
    # A later round with beta 1 is a demonstration, as under every method; its segment is frozen all the same.
    demo = method.rule(2, 1.0, policy)
    assert demo.beta == 1.0 and sorted(method.snapshots) == [0, 1]


def test_forward_training_leaves_an_idle_slot_to_the_expert():
    policy = SegmentedPolicy([Counting(-0.3), Counting(0.3)], 30)
    step = SegmentedDriving(policy, 1).step([_Steps(10), None], np.zeros((2, 96, 96, 3), np.uint8), np.zeros((2, 2)))
    assert step.expert_acts.tolist() == [False, True]


class _Steps:
    def __init__(self, length):
        self.result = type("Result", (), {"length": length})()
