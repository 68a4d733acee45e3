"""The DAgger family as small rules: who acts at a step, and which visited states the expert labels.

DAgger and its interactive variants differ in these two decisions only, so each
is a ``Method`` (chosen with ``--dagger.method``) that hands the rollout one
``Rule`` per round. The rollout asks the rule at every step and executes and
stores what it says; the loop (``callback.py``) is the same for all of them.

- ``dagger`` (Ross et al. 2011): a Bernoulli(beta) draw per step picks the expert
  or the learner; the expert labels every visited state.
- ``hg-dagger`` (Kelly et al. 2019): the learner drives; a simulated human, who
  reads the privileged state (``PIDExpert.track_error``), takes over when the car
  is further than ``hg_distance`` from the centre line or its heading is off by
  more than ``hg_heading``, and hands back once both are under half of that.
  Only the takeover steps are labelled.
- ``ensemble-dagger`` (Menda et al. 2019): a policy with ``--model.ensemble K``
  heads drives where its heads agree; where their doubt (the std of the heads'
  expected steering) passes a threshold, the expert acts and labels. The
  threshold is ``ensemble_threshold``, or, as ThriftyDAgger (Hoque et al. 2021)
  sets it, the quantile of the doubt over the states collected in earlier rounds
  that leaves ``ensemble_rate`` of them above it. Those are states the heads
  trained on, where doubt is lowest, so the rate on the learner's own new states
  comes out higher than ``ensemble_rate`` (``dagger/expert_steps`` says by how
  much). Only the doubt gate is built, not EnsembleDAgger's second gate on the
  learner's discrepancy from the expert.
- ``smile`` (Ross & Bagnell 2010): pi_n = (1 - alpha)^n expert + alpha sum_j
  (1 - alpha)^(j - 1) learner_j, j = 1..n: each round takes the new learner's
  share from the expert's, so the oldest learner weighs most. One is drawn at
  every step; every visited state is labelled. Training is on the aggregate, as
  DAgger's, not on the last round's data alone.

A round whose beta is 1 (round 0 of the default schedule) is the expert's
demonstration under every method: it drives and labels everything, which is the
behaviour-cloning start HG-DAgger and EnsembleDAgger assume.

- ``forward-training`` (Ross & Bagnell 2010): a non-stationary policy, one network
  per time segment of the episode. T = 1000 steps would need 1000 networks and
  1000 rounds, so the practical form is K segments of ceil(T / K) steps with
  K = ``dagger.rounds``: one segment per round, the number of networks the label
  budget pays for. Segment s's network is the learner as it stood after round s.
  Round r (r >= 1) drives segments 0..r-1 with their frozen networks, then the
  expert drives segment r and labels it, and the episode ends there: nothing
  after it would be labelled. The live network trains on the aggregate, which is
  the practical form here too: Ross & Bagnell train pi_t on time t's states
  alone, and with one round's data per segment that would leave each network a
  few thousand states. ``load_learner`` rebuilds the K networks from a checkpoint.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

METHODS = ("dagger", "hg-dagger", "ensemble-dagger", "smile", "forward-training")
# The methods' default settings (the callback's flags default to these).
HG_DISTANCE, HG_HEADING, ENSEMBLE_RATE, SMILE_ALPHA = 5.5, 0.6, 0.2, 0.5
# States of the aggregate the ensemble's doubt is measured on to set its threshold.
_THRESHOLD_SAMPLE = 2048


@dataclass
class Step:
    """A rule's decision for every env slot at one step.

    Attributes:
        expert_acts: bool [n], True where the expert's action is executed.
        labelled: bool [n], True where the state joins the aggregate with the expert's label.
        learner_actions: [n, 3] the learner's actions (where it ran), or None.
        stop: bool [n], True where the episode ends after this step (nothing after
            it would be labelled), or None: episodes end with the env's own end.
        steering_offset: float [n], added to the executed steering, which is then clipped to
            [-1, 1] (``Perturbed``; 0 where the actor's steering stands), or None: no offset.
    """

    expert_acts: np.ndarray
    labelled: np.ndarray
    learner_actions: np.ndarray | None
    stop: np.ndarray | None = None
    steering_offset: np.ndarray | None = None


class Rule:
    """One round's rule. ``episodes`` holds the slots' episodes (None for an idle slot);
    each has ``rng`` (its own draws), ``state`` (a dict the rule may keep per episode)
    and ``result`` (``result.length`` is the step)."""

    needs_learner = True

    def step(self, episodes: Sequence[Any], obs: np.ndarray, track_error: np.ndarray) -> Step:
        raise NotImplementedError

    def shipped(self) -> Rule:
        """The rule as sent to env workers: without a learner it does not drive."""
        return self


class BetaMixing(Rule):
    """pi = beta * expert + (1 - beta) * learner, every state labelled (validation and
    evaluation use it with beta 0: the learner alone)."""

    def __init__(self, beta: float, policy) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}.")
        if policy is None and beta < 1.0:
            raise ValueError("A learner policy is needed when beta < 1.")
        self.beta = beta
        self.policy = policy
        self.needs_learner = beta < 1.0

    def step(self, episodes, obs, track_error) -> Step:
        expert_acts = np.array([e.rng.random() < self.beta if e is not None else True for e in episodes])
        learner = act(self.policy, obs, episodes) if self.needs_learner else None
        return Step(expert_acts, np.ones(len(episodes), dtype=bool), learner)

    def shipped(self) -> Rule:
        return self if self.needs_learner else BetaMixing(self.beta, None)  # no torch in the workers


class Perturbed(Rule):
    """DART-style steering noise (Laskey et al. 2017) on top of ``rule``, in bursts: each step
    outside a burst starts one with probability ``rate``; for ``steps`` steps an offset drawn
    once from U(-scale, scale) is then added to the steering of whoever drives (clipped to
    [-1, 1]), and the pedals stay the actor's. The states a burst leads to (the road's edge,
    the grass, a car turned across the road) are labelled as ``rule`` says, so the expert's
    recoveries from them join the aggregate, which a learner that rarely leaves the road
    would otherwise never collect. The draws come from each episode's ``rng``, after the
    rule's, so the bursts are the same for any num_envs."""

    def __init__(self, rule: Rule, rate: float, steps: int, scale: float) -> None:
        check_perturbation(rate, steps, scale)
        self.rule, self.rate, self.steps, self.scale = rule, rate, steps, scale
        self.needs_learner = rule.needs_learner

    def step(self, episodes, obs, track_error) -> Step:
        step = self.rule.step(episodes, obs, track_error)
        step.steering_offset = np.zeros(len(episodes), dtype=np.float32)
        for slot, episode in enumerate(episodes):
            if episode is None:
                continue
            left, value = episode.state.get("burst", (0, 0.0))
            if left == 0 and episode.rng.random() < self.rate:
                left, value = self.steps, float(episode.rng.uniform(-self.scale, self.scale))
            if left:
                step.steering_offset[slot], left = value, left - 1
                episode.result.perturbed_steps += 1
            episode.state["burst"] = (left, value)
        return step

    def shipped(self) -> Rule:
        return Perturbed(self.rule.shipped(), self.rate, self.steps, self.scale)


def check_perturbation(rate: float, steps: int, scale: float) -> None:
    """Refuse burst settings that perturb nothing, or every step."""
    if not (0.0 < rate < 1.0 and steps >= 1 and 0.0 < scale <= 2.0):
        raise ValueError(
            f"--dagger.perturb_rate must be in (0, 1), --dagger.perturb_steps at least 1 and "
            f"--dagger.perturb_scale in (0, 2]; got {rate}, {steps} and {scale}."
        )


def act(policy, obs: np.ndarray, episodes: Sequence[Any]) -> np.ndarray:
    """The policy's actions; a non-stationary one (``act_at``) is told each slot's step. An idle
    slot (no episode) is not forwarded: the expert's action stands there, and the learner forwards
    each frame alone (``models.base.frame_by_frame``), so the others' actions do not change."""
    live = np.array([e is not None for e in episodes], dtype=bool)
    if live.all():
        return _act(policy, obs, episodes)
    actions = np.zeros((len(obs), 3), dtype=np.float32)
    if live.any():
        actions[live] = _act(policy, obs[live], [e for e in episodes if e is not None])
    return actions


def _act(policy, obs: np.ndarray, episodes: Sequence[Any]) -> np.ndarray:
    if hasattr(policy, "act_at"):
        return policy.act_at(obs, _steps(episodes))
    return policy.act(obs)


def _steps(episodes: Sequence[Any]) -> np.ndarray:
    """The step each slot's episode is at (0 for an idle slot)."""
    return np.array([e.result.length if e is not None else 0 for e in episodes], dtype=np.int64)


class HumanGate(Rule):
    """HG-DAgger's takeover: the learner drives until the car strays, then the expert
    until it is back; only the takeover states are labelled."""

    def __init__(self, policy, distance: float, heading: float) -> None:
        self.policy = policy
        self.distance = distance
        self.heading = heading

    def step(self, episodes, obs, track_error) -> Step:
        cross, heading = np.abs(track_error[:, 0]), np.abs(track_error[:, 1])
        unsafe = (cross > self.distance) | (heading > self.heading)
        safe_again = (cross < self.distance / 2) & (heading < self.heading / 2)
        takeover = np.zeros(len(episodes), dtype=bool)
        for slot, episode in enumerate(episodes):
            if episode is None:
                continue
            held = episode.state.get("takeover", False)
            held = (held and not safe_again[slot]) or unsafe[slot]
            episode.state["takeover"] = takeover[slot] = held
        return Step(takeover, takeover.copy(), self.policy.act(obs))


class DoubtGate(Rule):
    """EnsembleDAgger's gate: the expert acts and labels where the heads' doubt passes the threshold."""

    def __init__(self, policy, threshold: float) -> None:
        self.policy = policy
        self.threshold = threshold

    def step(self, episodes, obs, track_error) -> Step:
        actions, doubt = self.policy.act_with_doubt(obs)
        gated = doubt > self.threshold
        return Step(gated, gated.copy(), actions)


class StochasticMixture(Rule):
    """SMILe's policy: at each step one of the expert and the past learners, drawn by weight."""

    def __init__(self, policies: list, weights: np.ndarray) -> None:
        self.policies = policies  # [learner after round 0, ..., the current one]
        self.cumulative = np.cumsum(weights)  # expert first, then the policies in order

    def step(self, episodes, obs, track_error) -> Step:
        draws = np.array([e.rng.random() if e is not None else 0.0 for e in episodes])
        choice = np.minimum(np.searchsorted(self.cumulative, draws, side="right"), len(self.cumulative) - 1)
        # The drawn learner's action in each slot; the current learner's where the expert was drawn.
        learner = self.policies[-1].act(obs)
        for k, policy in enumerate(self.policies[:-1], start=1):
            picked = choice == k
            if picked.any():
                learner[picked] = policy.act(obs[picked])
        return Step(choice == 0, np.ones(len(episodes), dtype=bool), learner)


class SegmentedDriving(Rule):
    """Forward training's round ``segment``: the segments learnt so far drive their own
    steps, the expert drives this one and labels it, and the episode ends with it."""

    def __init__(self, policy: SegmentedPolicy, segment: int) -> None:
        self.policy = policy
        self.segment = segment

    def step(self, episodes, obs, track_error) -> Step:
        steps = _steps(episodes)
        segment = steps // self.policy.segment_length
        stop = (steps + 1) // self.policy.segment_length > self.segment
        idle = np.array([e is None for e in episodes])  # an idle slot takes the expert's action, as in every rule
        return Step((segment >= self.segment) | idle, segment == self.segment, self.policy.act_at(obs, steps), stop)


class SegmentedPolicy:
    """A non-stationary policy: network k acts at the steps of segment k (the last one
    beyond them); ``act_at(frames, steps)`` is its ``act``. ``train``/``eval`` and
    ``training`` apply to every network, as a module's would (this module imports no
    torch: the env workers import it)."""

    def __init__(self, segments: Sequence[Any], segment_length: int) -> None:
        if segment_length < 1 or not segments:
            raise ValueError(f"A segmented policy needs networks and a segment length >= 1, got {segment_length}.")
        self.segments = list(segments)
        self.segment_length = segment_length
        self.action_set = segments[0].action_set

    @property
    def training(self) -> bool:
        return any(s.training for s in self.segments)

    def train(self, mode: bool = True) -> SegmentedPolicy:
        for s in self.segments:
            s.train(mode)
        return self

    def eval(self) -> SegmentedPolicy:
        return self.train(False)

    def act_at(self, obs: np.ndarray, steps: np.ndarray) -> np.ndarray:
        which = np.minimum(np.asarray(steps) // self.segment_length, len(self.segments) - 1)
        actions = np.empty((len(obs), 3), dtype=np.float32)
        for k in np.unique(which):
            actions[which == k] = self.segments[k].act(obs[which == k])
        return actions

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise TypeError("A forward-training policy acts by the step; call act_at(frames, steps).")


def _past(policy, weights: dict[str, Any]):
    """A frozen copy of ``policy`` holding ``weights`` (an earlier round's learner)."""
    past = copy.deepcopy(policy)
    past._compiled_forward = None  # a copied torch.compile wrapper would still call the live module
    past.load_state_dict(weights)
    return past.eval()  # it only acts: in eval mode its act() switches nothing


def _snapshot(policy) -> dict[str, Any]:
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


class Method:
    """A DAgger variant: its settings, its rule for each round, and what it must keep across rounds."""

    name = "dagger"

    def rule(self, round_index: int, beta: float, policy, aggregate=None) -> Rule:
        """The rule of round ``round_index``; ``aggregate`` is the store of D so far."""
        return BetaMixing(beta, policy)

    def round_metrics(self, round_index: int) -> dict[str, float]:
        """What the method chose for a round, for the loggers and history.json."""
        return {}

    def learner(self, policy):
        """The pure learner that validation and tests drive: the live policy, except for
        a non-stationary method."""
        return policy

    def check(self, policy) -> None:
        """Refuse a policy the method cannot drive (raise ``ValueError``)."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class HGDAgger(Method):
    name = "hg-dagger"

    def __init__(self, distance: float, heading: float) -> None:
        if distance <= 0 or heading <= 0:
            raise ValueError(f"dagger.hg_distance and dagger.hg_heading must be > 0, got {distance} and {heading}.")
        self.distance = distance
        self.heading = heading

    def rule(self, round_index, beta, policy, aggregate=None) -> Rule:
        return BetaMixing(1.0, policy) if beta >= 1.0 else HumanGate(policy, self.distance, self.heading)


class EnsembleDAgger(Method):
    name = "ensemble-dagger"

    def __init__(self, threshold: float | None, rate: float, seed: int) -> None:
        if threshold is None and not 0.0 < rate < 1.0:
            raise ValueError(f"dagger.ensemble_rate must be in (0, 1), got {rate}.")
        if threshold is not None and threshold < 0:
            raise ValueError(f"dagger.ensemble_threshold must be >= 0, got {threshold}.")
        self.threshold = threshold
        self.rate = rate
        self.seed = seed
        self.thresholds: dict[int, float] = {}  # per round, for the record

    def check(self, policy) -> None:
        if getattr(policy, "ensemble_size", 1) < 2:
            raise ValueError(
                "dagger.method ensemble-dagger needs a policy with several heads; "
                "set --model.ensemble 5 (or any K >= 2)."
            )

    def rule(self, round_index, beta, policy, aggregate=None) -> Rule:
        if beta >= 1.0:
            return BetaMixing(1.0, policy)
        threshold = self.threshold
        if threshold is None:
            threshold = self._calibrate(round_index, policy, aggregate)
        self.thresholds[round_index] = threshold
        return DoubtGate(policy, threshold)

    def round_metrics(self, round_index: int) -> dict[str, float]:
        return {"ensemble_threshold": self.thresholds[round_index]} if round_index in self.thresholds else {}

    def _calibrate(self, round_index: int, policy, aggregate) -> float:
        """The doubt that ``rate`` of the earlier rounds' states pass (ThriftyDAgger's tau).

        Only earlier rounds: the round's own episodes, some kept from before a crash or
        committed by a faster DDP rank, would make the threshold depend on timing.
        """
        frames = _sample_frames(aggregate, _THRESHOLD_SAMPLE, (self.seed, round_index), round_index)
        doubts = np.concatenate([policy.act_with_doubt(frames[i : i + 256])[1] for i in range(0, len(frames), 256)])
        return float(np.quantile(doubts, 1.0 - self.rate))

    def state_dict(self) -> dict[str, Any]:
        return {"thresholds": {str(k): v for k, v in self.thresholds.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.thresholds = {int(k): float(v) for k, v in state.get("thresholds", {}).items()}


class SMILe(Method):
    name = "smile"

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"dagger.smile_alpha must be in (0, 1], got {alpha}.")
        self.alpha = alpha
        self.snapshots: dict[int, dict[str, Any]] = {}  # round -> the learner's weights when it was collected

    def weights(self, learners: int) -> np.ndarray:
        """Expert first, then the learners oldest first: (1-a)^n, then a (1-a)^(j-1) for j = 1..n."""
        a, n = self.alpha, learners
        return np.array([(1 - a) ** n] + [a * (1 - a) ** j for j in range(n)])

    def rule(self, round_index, beta, policy, aggregate=None) -> Rule:
        if beta >= 1.0 or round_index == 0:
            return BetaMixing(1.0, policy)
        self.snapshots[round_index] = _snapshot(policy)
        learners = [_past(policy, self.snapshots[r]) for r in sorted(self.snapshots)[:-1]]
        return StochasticMixture([*learners, policy], self.weights(len(learners) + 1))

    def state_dict(self) -> dict[str, Any]:
        return {"snapshots": {str(k): v for k, v in self.snapshots.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.snapshots = {int(k): v for k, v in state.get("snapshots", {}).items()}


class ForwardTraining(Method):
    name = "forward-training"

    def __init__(self, rounds: int, max_episode_steps: int) -> None:
        self.segment_length = math.ceil(max_episode_steps / max(rounds, 1))
        if rounds < 2 or (rounds - 1) * self.segment_length >= max_episode_steps:
            raise ValueError(
                f"dagger.method forward-training needs at least 2 rounds (one per time segment), each segment "
                f"starting inside the episode; got {rounds} rounds of {max_episode_steps} steps."
            )
        self.snapshots: dict[int, dict[str, Any]] = {}  # segment -> its network's weights, once frozen

    def rule(self, round_index, beta, policy, aggregate=None) -> Rule:
        if round_index == 0:
            return BetaMixing(1.0, policy)  # the demonstration: segment 0's network trains on it
        self.snapshots[round_index - 1] = _snapshot(policy)  # segment r-1's network is frozen now
        if beta >= 1.0:  # a demonstration round, as under every method; the segment is frozen all the same
            return BetaMixing(1.0, policy)
        return SegmentedDriving(self.learner(policy), round_index)

    def learner(self, policy) -> SegmentedPolicy:
        """The frozen segments' networks, then the live one for the rest."""
        return segmented(policy, self.snapshots, self.segment_length)

    def round_metrics(self, round_index: int) -> dict[str, float]:
        return {"segment_length": float(self.segment_length)} if round_index > 0 else {}

    def state_dict(self) -> dict[str, Any]:
        return {"segment_length": self.segment_length, "snapshots": {str(k): v for k, v in self.snapshots.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "segment_length" not in state and state:
            raise ValueError(
                "This run was not trained with --dagger.method forward-training; resume it with its own method."
            )
        stored = state.get("segment_length", self.segment_length)
        if stored != self.segment_length:
            raise ValueError(
                f"This forward-training run has segments of {stored} steps, but --dagger.rounds and "
                f"--dagger.max_episode_steps now make them {self.segment_length}; resume with the run's own settings."
            )
        self.snapshots = {int(k): v for k, v in state.get("snapshots", {}).items()}


def segmented(policy, snapshots: dict[int, dict[str, Any]], segment_length: int) -> SegmentedPolicy:
    """``policy`` behind the frozen networks of ``snapshots`` (segment -> weights, segments 0..n-1)."""
    if sorted(snapshots) != list(range(len(snapshots))):
        raise ValueError(f"Forward training's frozen segments must be 0..n-1, got {sorted(snapshots)}.")
    return SegmentedPolicy([*(_past(policy, snapshots[k]) for k in sorted(snapshots)), policy], segment_length)


def load_learner(path):
    """The learner a checkpoint holds: its policy (``load_policy``), or, for a
    forward-training run, the segmented policy of its frozen networks and that policy."""
    from dagger_lightning.models.base import policy_from_checkpoint, read_checkpoint

    checkpoint = read_checkpoint(path)  # read once: the policy and the callback's state
    policy = policy_from_checkpoint(checkpoint, path)
    for state in checkpoint.get("callbacks", {}).values():
        method = state.get("method", {}) if isinstance(state, dict) else {}
        if "segment_length" in method:
            snapshots = {int(k): v for k, v in method["snapshots"].items()}
            return segmented(policy, snapshots, int(method["segment_length"])).eval()
    return policy


def make_method(name: str, seed: int = 0, rounds: int = 4, max_episode_steps: int = 1000, **settings: Any) -> Method:
    """The method called ``name``; ``settings`` are the callback's ``dagger.*`` flags of that method
    (``hg_distance``, ``hg_heading``, ``ensemble_threshold``, ``ensemble_rate``, ``smile_alpha``),
    defaulting to the constants above; forward training's segments follow ``rounds`` and
    ``max_episode_steps``."""
    if name == "dagger":
        return Method()
    if name == "hg-dagger":
        return HGDAgger(settings.get("hg_distance", HG_DISTANCE), settings.get("hg_heading", HG_HEADING))
    if name == "ensemble-dagger":
        return EnsembleDAgger(settings.get("ensemble_threshold"), settings.get("ensemble_rate", ENSEMBLE_RATE), seed)
    if name == "smile":
        return SMILe(settings.get("smile_alpha", SMILE_ALPHA))
    if name == "forward-training":
        return ForwardTraining(rounds, max_episode_steps)
    raise ValueError(f"Unknown dagger.method {name!r}; valid: {', '.join(METHODS)}.")


def _sample_frames(aggregate, count: int, seed: tuple[int, ...], before_round: int) -> np.ndarray:
    """Up to ``count`` frames of the rounds before ``before_round``, drawn without replacement from ``seed``."""
    arrays = [a for shard, a in zip(aggregate.shards(), aggregate.open()) if shard["round"] < before_round]
    sizes = np.array([len(meta) for _, meta in arrays], dtype=np.int64)
    if sizes.sum() == 0:
        raise RuntimeError(
            f"No states before round {before_round} to set the ensemble's threshold on; "
            "give --dagger.ensemble_threshold or start with a demonstration round (beta 1)."
        )
    rows = np.sort(np.random.default_rng(list(seed)).choice(sizes.sum(), min(count, sizes.sum()), replace=False))
    starts = np.concatenate([[0], np.cumsum(sizes)])
    shard = np.searchsorted(starts, rows, side="right") - 1
    return np.stack([arrays[s][0][r - starts[s]] for s, r in zip(shard, rows)])
