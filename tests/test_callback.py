"""DAggerCallback's settings: palette lists and the collection decode checked in one sentence, env workers
sized to the cores; and its warning before a fit's rounds could fill the disk."""

import warnings

import pytest
import torch

from dagger_lightning.dagger import rollout as rollout_module
from dagger_lightning.dagger.callback import DAggerCallback, replaces_best
from dagger_lightning.data import META_DTYPE, AggregateStore
from dagger_lightning.data.store import bytes_bound
from dagger_lightning.evaluation import evaluate as evaluate_module


def test_palette_lists_are_checked():
    with pytest.raises(ValueError, match="Unknown palette 'pink'; valid palettes are"):
        DAggerCallback(palette=["normal", "pink"])
    with pytest.raises(ValueError, match="names a palette twice"):
        DAggerCallback(validation_palettes=["normal", "normal"])
    callback = DAggerCallback(palette=["normal", "random"])
    assert callback.palettes == ("normal", "random") and callback.validation_palettes == ("normal", "random")
    weighted = DAggerCallback(palette=["normal", "random", "random"])  # random in two episodes of three
    assert weighted.palettes == ("normal", "random", "random") and weighted.validation_palettes == ("normal", "random")
    assert DAggerCallback(palette="random", validation_palettes=["normal", "green"]).validation_palettes == (
        "normal", "green")  # fmt: skip


def test_collect_decode_is_checked():
    assert DAggerCallback(collect_decode="argmax").collect_decode == "argmax"
    assert DAggerCallback().collect_decode is None  # the rollouts read the steering as the model does
    with pytest.raises(ValueError, match="Unknown --dagger.collect_decode 'mode'; valid: argmax, expected, local"):
        DAggerCallback(collect_decode="mode")
    with pytest.raises(ValueError, match="applies under --dagger.method dagger, hg-dagger, ensemble-dagger, not smile"):
        DAggerCallback(collect_decode="argmax", method="smile")


def test_keep_rounds_is_refused_under_forward_training():
    assert DAggerCallback(keep_rounds=True).keep_rounds
    for kept in ({"keep_rounds": True}, {"keep_rounds": True, "snapshot_rounds": 3}):
        with pytest.raises(ValueError, match="set them to false and 0 .configs/quickstart.yaml sets them. or use"):
            DAggerCallback(method="forward-training", rounds=2, **kept)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"average_rounds": 1}, "average_rounds must be 0 .off. or from 2 to --dagger.rounds .4., got 1"),
        ({"average_rounds": 5}, "average_rounds must be 0 .off. or from 2 to --dagger.rounds .4., got 5"),
        ({"average_rounds": 2, "reinit_each_round": True}, "takes neither --dagger.reinit_each_round"),
        ({"average_rounds": 2, "method": "forward-training"}, "nor --dagger.method forward-training"),
    ],
)
def test_average_rounds_refuses_what_it_cannot_average(kwargs, message):
    assert DAggerCallback(average_rounds=4).average_rounds == 4
    with pytest.raises(ValueError, match=message):
        DAggerCallback(rounds=4, **kwargs)


def test_mean_state_averages_floats_and_keeps_the_last_integers():
    from dagger_lightning.models.ensemble import mean_state

    states = [
        {"w": torch.tensor([1.0, 2.0]), "n": torch.tensor(3)},
        {"w": torch.tensor([3.0, 5.0]), "n": torch.tensor(7)},
    ]
    mean = mean_state(states)
    assert torch.equal(mean["w"], torch.tensor([2.0, 3.5])) and mean["n"].item() == 7
    with pytest.raises(ValueError, match="at least 2 state dicts, got 1"):
        mean_state(states[:1])
    with pytest.raises(ValueError, match="different entries"):
        mean_state([states[0], {"w": torch.zeros(2)}])


def _selected(scores, margin):
    best, kept = float("-inf"), None
    for i, score in enumerate(scores):
        if replaces_best(score, best, margin):
            best, kept = max(best, score), i
    return kept


def test_selection_margin_keeps_the_latest_round_within_it_of_the_best():
    scores = [105.0, 768.2, 909.2, 925.7, 918.1, 924.3]
    assert _selected(scores, 0) == 3  # the highest score
    assert _selected(scores, 10) == 5  # the latest within 10 of 925.7
    assert _selected(scores, 5) == 5 and _selected(scores, 1) == 3
    assert _selected([918.9, 861.3, 903.9], 10) == 0  # a round 15 under the best does not replace it
    assert _selected([900.0, 930.0, 921.0, 925.0], 10) == 3  # the reference stays the best score, 930
    assert _selected([900.0, 930.0, 921.0, 919.0], 10) == 2
    with pytest.raises(ValueError, match="selection_margin must be at least 0 .* got -1"):
        DAggerCallback(selection_margin=-1)


def test_a_checkpoint_from_before_the_margin_resumes_with_its_best_round():
    callback = DAggerCallback()
    state = callback.state_dict()
    del state["selected_round"]
    state["best_return"] = 910.0
    state["history"] = [{"round": 0.0, "selection_score": 500.0}, {"round": 1.0, "selection_score": 910.0},
                        {"round": 2.0, "selection_score": 905.0}]  # fmt: skip
    callback.load_state_dict(state)
    assert callback.selected_round == 1


def test_the_collection_rollouts_read_the_steering_as_collect_decode(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from dagger_lightning.dagger import callback as callback_module
    from dagger_lightning.data.datamodule import AggregatedDataModule
    from dagger_lightning.data.store import AggregateStore
    from dagger_lightning.models import FeedForwardPolicy

    seen = []  # how the learner read its steering while the round's rollouts ran
    monkeypatch.setattr(callback_module, "rollout", lambda *args, policy=None, **kwargs: seen.append(
        (policy.steering_decode, policy.hparams.steering_decode)) or [])  # fmt: skip
    datamodule = AggregatedDataModule()
    datamodule.store = AggregateStore(tmp_path / "data")
    trainer = SimpleNamespace(global_rank=0, world_size=1, is_global_zero=True,
                              strategy=SimpleNamespace(barrier=lambda: None),
                              datamodule=datamodule, loggers=[], global_step=0)  # fmt: skip
    policy = FeedForwardPolicy()  # reads expected
    for decode, read in ((None, "expected"), ("argmax", "argmax"), ("local", "local")):
        callback = DAggerCallback(collect_decode=decode, beta="constant", beta_value=0.5)
        callback._envs = object()  # no env workers: the rollout is the stand-in above
        callback._collect(trainer, policy, 1, resumed=True)
        assert seen[-1] == (read, "expected")  # the hyperparameter a checkpoint records stays the policy's own
        assert policy.steering_decode == "expected"


def test_only_the_collection_rollouts_are_perturbed(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from dagger_lightning.dagger import callback as callback_module
    from dagger_lightning.dagger.methods import BetaMixing, Perturbed
    from dagger_lightning.data.datamodule import AggregatedDataModule
    from dagger_lightning.data.store import AggregateStore
    from dagger_lightning.models import FeedForwardPolicy

    with pytest.raises(ValueError, match="--dagger.perturb_rate must be in .0, 1., .* got 1.5, 10 and 1.0"):
        DAggerCallback(perturb_rate=1.5)
    with pytest.raises(ValueError, match="got 0.01, 0 and 1.0"):
        DAggerCallback(perturb_rate=0.01, perturb_steps=0)
    rules = []
    monkeypatch.setattr(callback_module, "rollout", lambda *args, rule=None, **kwargs: rules.append(rule) or [])
    datamodule = AggregatedDataModule()
    datamodule.store = AggregateStore(tmp_path / "data")
    trainer = SimpleNamespace(global_rank=0, world_size=1, is_global_zero=True,
                              strategy=SimpleNamespace(barrier=lambda: None),
                              datamodule=datamodule, loggers=[], global_step=0)  # fmt: skip
    for rate, wrapped in ((0.0, False), (0.002, True)):
        callback = DAggerCallback(perturb_rate=rate, perturb_steps=7, perturb_scale=0.5, beta="constant",
                                  beta_value=0.5)  # fmt: skip
        callback._envs = object()  # no env workers: the rollout is the stand-in above
        callback._collect(trainer, FeedForwardPolicy(), 1, resumed=True)
        rule = rules[-1]
        assert isinstance(rule, Perturbed) == wrapped
        inner = rule.rule if wrapped else rule
        assert isinstance(inner, BetaMixing) and inner.beta == 0.5
        if wrapped:
            assert (rule.rate, rule.steps, rule.scale) == (0.002, 7, 0.5)


def test_collect_decode_is_refused_for_a_regression_policy(tmp_path):
    from types import SimpleNamespace

    from dagger_lightning.data.datamodule import AggregatedDataModule
    from dagger_lightning.models import PilotNetPolicy

    trainer = SimpleNamespace(datamodule=AggregatedDataModule())
    with pytest.raises(ValueError, match="--dagger.collect_decode argmax reads a steering head's classes; PilotNetPol"):
        DAggerCallback(collect_decode="argmax").setup(trainer, PilotNetPolicy(), "fit")


def test_env_workers_default_to_the_available_cores(monkeypatch):
    monkeypatch.setattr(rollout_module.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert DAggerCallback().num_envs == 8  # two env slots per core
    assert DAggerCallback(num_envs=1).num_envs == 1  # a config that sets a number keeps it
    made = []
    monkeypatch.setattr(evaluate_module, "make_vector_env", lambda n, *a, **k: made.append(n) or _Stop())
    with pytest.raises(_Stopped):
        evaluate_module.evaluate(policy="expert", episodes=1)
    with pytest.raises(_Stopped):
        evaluate_module.evaluate(policy="expert", episodes=1, num_envs=3)
    assert made == [8, 3]
    assert evaluate_module.build_parser().parse_args([]).num_envs is None  # the CLI leaves the choice to the cores


class _Stopped(Exception):
    pass


class _Stop:
    """A vector env stand-in that ends the evaluation at its first use."""

    num_envs = 1

    def reset(self, *args, **kwargs):
        raise _Stopped

    def close(self):
        pass


def test_rounds_before_validate_from_are_recorded_but_not_validated(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from dagger_lightning.data.datamodule import AggregatedDataModule
    from dagger_lightning.data.store import AggregateStore

    datamodule = AggregatedDataModule()
    datamodule.store = AggregateStore(tmp_path / "data")
    trainer = SimpleNamespace(datamodule=datamodule)
    callback = DAggerCallback(rounds=3, validate_from=2)
    validated = []
    monkeypatch.setattr(callback, "_validate", lambda trainer, module, i: validated.append(i))
    monkeypatch.setattr(callback, "_write_history", lambda trainer, module: None)
    monkeypatch.setattr(callback, "_choose_policy", lambda trainer, module: None)  # after the last round
    callback.labels = {0: {"labels": 100, "expert_steps": 100}, 1: {"labels": 50, "expert_steps": 20}}
    for i in range(3):
        callback.end_of_round(trainer, None, i)  # collected_rounds 0: no next round is collected here
    assert validated == [2]
    assert callback.history == [
        {"round": 0.0, "beta": 1.0, "dataset_size": 0.0, "labels_total": 100.0},
        {"round": 1.0, "beta": 0.0, "dataset_size": 0.0, "labels_total": 150.0},
    ]  # labels, no return; round 2's record is _validate's
    assert callback.best_return == float("-inf") and callback.selected_round is None
    assert DAggerCallback(rounds=3).validate_from == 0
    with pytest.raises(ValueError, match=r"validate_from must be below --dagger.rounds \(3\), got 3"):
        DAggerCallback(rounds=3, validate_from=3)
    with pytest.raises(ValueError, match="validate_from must be at least 0, got -1"):
        DAggerCallback(validate_from=-1)


def test_a_fit_warns_once_when_its_rounds_could_fill_the_disk(tmp_path, monkeypatch):
    store = AggregateStore(tmp_path / "data")
    callback = DAggerCallback(rounds=7, episodes_per_round=10)
    # Rounds 3-6 left, round 3 with 4 episodes still to drive: 34 episodes of at most 1000 states.
    need = bytes_bound(34, 1000, (96, 96, 3))
    assert need == 34 * (1000 * (96 * 96 * 3 + META_DTYPE.itemsize) + 96 * 96 * 3)
    monkeypatch.setattr(AggregateStore, "free_bytes", lambda self: need)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        callback._warn_if_the_disk_runs_short(store, 3, 4)  # room enough: silent
    monkeypatch.setattr(AggregateStore, "free_bytes", lambda self: need - 1)
    with pytest.warns(
        UserWarning,
        match=r"DAgger rounds 3-6 may write up to 0\.94 GB of states to '.*data', and "
        r"0\.94 GB is free there: if the disk fills, the fit stops with everything written kept",
    ):
        callback._warn_if_the_disk_runs_short(store, 3, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        callback._warn_if_the_disk_runs_short(store, 4, 10)  # once a fit


def test_the_disk_warning_counts_every_rank_writing_into_the_store(tmp_path, monkeypatch):
    store = AggregateStore(tmp_path / "data")
    # Rank 0 has 4 episodes of round 3 left, then rounds 4-6; the other rank all of rounds 3-6.
    need = bytes_bound(34 + 40, 1000, (96, 96, 3))
    monkeypatch.setattr(AggregateStore, "free_bytes", lambda self: need)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DAggerCallback(rounds=7, episodes_per_round=10)._warn_if_the_disk_runs_short(store, 3, 4, world_size=2)
    monkeypatch.setattr(AggregateStore, "free_bytes", lambda self: need - 1)
    with pytest.warns(UserWarning, match=r"DAgger rounds 3-6 may write up to 2\.05 GB"):
        DAggerCallback(rounds=7, episodes_per_round=10)._warn_if_the_disk_runs_short(store, 3, 4, world_size=2)


@pytest.mark.parametrize(
    ("rule", "score", "policy"),
    [
        ("margin", 898.0, ["round4.ckpt", "round5.ckpt", "round6.ckpt"]),  # 2 below best.ckpt's 900: within
        ("margin", 897.9, ["best.ckpt"]),
        ("always", 500.0, ["round4.ckpt", "round5.ckpt", "round6.ckpt"]),
    ],
)
def test_the_snapshot_of_the_last_rounds_is_the_policy_by_its_rule(tmp_path, monkeypatch, rule, score, policy):
    import json
    from types import SimpleNamespace

    from dagger_lightning.dagger import callback as callback_module
    from dagger_lightning.dagger import methods
    from dagger_lightning.models import ensemble

    callback = DAggerCallback(rounds=7, validate_from=3, keep_rounds=True, snapshot_rounds=3, snapshot_rule=rule,
                              selection_margin=2)  # fmt: skip
    callback.history = [{"round": float(i)} for i in range(3)]
    callback.history += [{"round": float(i), "selection_score": s} for i, s in zip(range(3, 7), (880, 900, 870, 899))]
    callback.selected_round = 4  # round 6 scored within the margin of it, but after: best.ckpt holds round 4
    loaded = []
    monkeypatch.setattr(methods, "load_learner", lambda path: loaded.append(path.name) or path.name)
    monkeypatch.setattr(ensemble, "EnsemblePolicy", lambda members: tuple(members))
    monkeypatch.setattr(callback, "_validation_rollouts", lambda trainer, module, snapshot, label: {"normal": [score]})
    monkeypatch.setattr(callback_module, "summarise", lambda results: {"return_mean": results[0]})
    trainer = SimpleNamespace(default_root_dir=str(tmp_path), is_global_zero=True, loggers=[])
    (tmp_path / "checkpoints").mkdir()
    callback._choose_policy(trainer, None)
    assert loaded == ["round4.ckpt", "round5.ckpt", "round6.ckpt"]  # the last 3 validated rounds
    written = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())
    assert written == callback.policy and written["checkpoints"] == policy
    assert (
        written["snapshot_score"] == score and written["best_score"] == 900 and written["snapshot_rounds"] == [4, 5, 6]
    )


def test_without_a_snapshot_the_policy_is_best_ckpt(tmp_path):
    import json
    from types import SimpleNamespace

    callback = DAggerCallback(rounds=2)
    (tmp_path / "checkpoints").mkdir()
    callback._choose_policy(SimpleNamespace(default_root_dir=str(tmp_path), is_global_zero=True), None)
    assert json.loads((tmp_path / "checkpoints" / "policy.json").read_text()) == {"checkpoints": ["best.ckpt"]}
