"""The weight average of --dagger.ema_decay: its arithmetic, its swap, and where the DAgger callback uses it."""

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from dagger_lightning.dagger import callback as callback_module
from dagger_lightning.dagger.averaging import TRAINING_WEIGHTS, WeightEMA
from dagger_lightning.dagger.callback import DAggerCallback


def _net():
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))


def _states_equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_the_average_follows_the_warmed_up_decay_and_copies_integers():
    net, ema = _net(), WeightEMA(0.9)
    assert [ema.decay_at(n) for n in range(4)] == [0.0, 2 / 11, 3 / 12, 4 / 13]
    assert ema.decay_at(1000) == 0.9  # the cap
    expected = None
    for step in range(30):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
        net.train()(torch.randn(4, 3))  # moves the batch-norm statistics and counts the batch
        state = {k: v.clone() for k, v in net.state_dict().items()}
        if expected is None:
            expected = state
        else:
            d = min(0.9, (1 + step) / (10 + step))
            expected = {k: d * expected[k] + (1 - d) * v if v.is_floating_point() else v for k, v in state.items()}
        ema.update(net)
    assert ema.updates == 30
    for name, value in expected.items():
        torch.testing.assert_close(ema.average[name], value, rtol=1e-5, atol=1e-6)
    assert ema.average["1.num_batches_tracked"] == 30  # copied, not averaged
    assert not torch.equal(ema.average["0.weight"], net.state_dict()["0.weight"])


def test_the_swap_puts_the_average_in_and_gives_the_weights_back_exactly():
    net, ema = _net(), WeightEMA(0.5)
    with ema.swapped_in(net):  # nothing averaged yet: the module keeps its weights
        assert not ema.swapped
    for _ in range(3):
        with torch.no_grad():
            net[0].weight.mul_(2.0)
        ema.update(net)
    trained = {k: v.clone() for k, v in net.state_dict().items()}
    average = {k: v.clone() for k, v in ema.average.items()}
    with ema.swapped_in(net):
        assert _states_equal(net.state_dict(), average) and ema.swapped
        with pytest.raises(RuntimeError, match="cannot be updated while it is swapped"):
            ema.update(net)
        policy, training = ({k: v.clone() for k, v in st.items()} for st in ema.policy_and_training(net.state_dict()))
    assert _states_equal(net.state_dict(), trained) and _states_equal(ema.average, average)
    assert _states_equal(policy, average) and _states_equal(training, trained)
    assert _states_equal(ema.policy_and_training(net.state_dict())[0], average)  # the same, unswapped


def test_bad_decays_and_settings_are_refused_in_one_sentence():
    for decay in (1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=rf"--dagger.ema_decay must be 0 \(off\) or in \(0, 1\).*got {decay}\."):
            DAggerCallback(ema_decay=decay)
    for kwargs in ({"reinit_each_round": True}, {"average_rounds": 2}, {"method": "smile"}):
        with pytest.raises(ValueError, match="--dagger.ema_decay averages the weights of rounds that warm-start"):
            DAggerCallback(ema_decay=0.999, **kwargs)
    assert DAggerCallback().ema is None


def _trainer(tmp_path):
    from dagger_lightning.data.datamodule import AggregatedDataModule
    from dagger_lightning.data.store import AggregateStore

    datamodule = AggregatedDataModule()
    datamodule.store = AggregateStore(tmp_path / "data")
    return SimpleNamespace(global_rank=0, world_size=1, is_global_zero=True,
                           strategy=SimpleNamespace(barrier=lambda: None),
                           datamodule=datamodule, loggers=[], global_step=0, default_root_dir=str(tmp_path),
                           checkpoint_callbacks=[], save_checkpoint=lambda *args, **kwargs: None)  # fmt: skip


def test_the_rollouts_and_checkpoints_hold_the_average_and_the_optimiser_keeps_its_weights(tmp_path, monkeypatch):
    from dagger_lightning.models import FeedForwardPolicy

    policy = FeedForwardPolicy()
    callback = DAggerCallback(ema_decay=0.99, beta="constant", beta_value=0.5, rounds=3)
    callback._envs = object()  # no env workers: the rollouts are the stand-in below
    for _ in range(5):
        with torch.no_grad():
            for p in policy.parameters():
                p.add_(0.01)
        callback.on_train_batch_end(None, policy)
    trained = {k: v.clone() for k, v in policy.state_dict().items()}
    average = {k: v.clone() for k, v in callback.ema.average.items()}
    assert not _states_equal(trained, average)
    driven = []  # the weights each rollout drove with
    monkeypatch.setattr(callback_module, "rollout", lambda *args, **kwargs: driven.append(
        {k: v.clone() for k, v in policy.state_dict().items()}) or [SimpleNamespace(video=None)])  # fmt: skip
    monkeypatch.setattr(callback, "_log_collection", lambda *args: None)
    monkeypatch.setattr(callback, "_log_media", lambda *args: None)
    monkeypatch.setattr(callback, "_write_history", lambda *args: None)
    monkeypatch.setattr(callback_module, "summarise", lambda results: {k: 0.0 for k in (
        "return_mean", "return_std", "return_min", "lap_rate", "stalled_rate", "expert_agreement")})  # fmt: skip
    saved = []  # what a checkpoint written inside the swap (best.ckpt, the resume point) would hold
    trainer = _trainer(tmp_path)
    trainer.save_checkpoint = lambda *args, **kwargs: saved.append(_checkpoint(callback, policy))
    callback._next_round(trainer, policy, 1)  # the resume point, then the collection
    callback.end_of_round(trainer, policy, 0)  # round 0 validated (validate_from 0): best.ckpt
    assert len(driven) == 2 and all(_states_equal(state, average) for state in driven)
    assert _states_equal(policy.state_dict(), trained)  # the optimiser's weights are back
    assert len(saved) == 2
    for checkpoint in saved + [_checkpoint(callback, policy)]:  # inside the swap and outside it
        assert _states_equal(checkpoint["state_dict"], average)
        assert _states_equal(checkpoint[TRAINING_WEIGHTS], trained)

    # Resumed: Lightning loads state_dict (the average) into a fresh module, then the callbacks.
    fresh, resumed = FeedForwardPolicy(), DAggerCallback(ema_decay=0.99, beta="constant", beta_value=0.5, rounds=3)
    checkpoint = saved[-1]
    fresh.load_state_dict(checkpoint["state_dict"])
    resumed.on_load_checkpoint(None, fresh, checkpoint)
    resumed.load_state_dict({**callback.state_dict()})
    assert _states_equal(fresh.state_dict(), trained) and _states_equal(resumed.ema.average, average)
    assert resumed.ema.updates == callback.ema.updates == 5
    with pytest.raises(ValueError, match="trained with --dagger.ema_decay 0.99; resume it with that value, not 0.0"):
        DAggerCallback(beta="constant", beta_value=0.5, rounds=3).load_state_dict(callback.state_dict())


def _checkpoint(callback, policy):
    """What a checkpoint written now holds (copied, as torch.save writes it before the weights move)."""
    checkpoint = {"state_dict": policy.state_dict()}
    callback.on_save_checkpoint(None, policy, checkpoint)
    return {key: {k: v.clone() for k, v in state.items()} for key, state in checkpoint.items()}
