import math
from types import SimpleNamespace

import pytest
import torch

from dagger_lightning.dagger.callback import DAggerCallback
from dagger_lightning.dagger.schedules import BetaSchedule, round_lr_factor


def test_schedules():
    assert [BetaSchedule("first-round-only", 3)(i) for i in range(3)] == [1.0, 0.0, 0.0]
    assert [BetaSchedule("constant", 3, value=1.0)(i) for i in range(3)] == [1.0, 1.0, 1.0]
    assert [BetaSchedule("linear", 3)(i) for i in range(3)] == [1.0, 0.5, 0.0]
    assert [BetaSchedule("exponential", 3, decay=0.5)(i) for i in range(3)] == [1.0, 0.5, 0.25]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"name": "cosine"}, "valid: constant, linear, exponential, first-round-only"),
        ({"value": 1.5, "name": "constant"}, r"beta_value must be in \[0, 1\]"),
        ({"rounds": 0}, "rounds must be at least 1"),
    ],
)
def test_bad_schedules(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BetaSchedule(**kwargs)


def test_the_cosine_falls_from_the_full_rate_towards_zero_within_a_round():
    assert [round_lr_factor("constant", step, 10) for step in (0, 5, 9)] == [1.0, 1.0, 1.0]
    assert round_lr_factor("cosine", 0, 10) == 1.0
    assert round_lr_factor("cosine", 5, 10) == pytest.approx(0.5)
    assert round_lr_factor("cosine", 10, 10) == pytest.approx(0.0)
    factors = [round_lr_factor("cosine", step, 10) for step in range(10)]
    assert all(a > b for a, b in zip(factors, factors[1:]))


def _learning_rates(callback, optimizer, epochs, batches):
    """The learning rate of each optimiser step, as the callback sets it before the step."""
    seen = []
    for epoch in range(epochs):
        trainer = SimpleNamespace(current_epoch=epoch, num_training_batches=batches, optimizers=[optimizer])
        for batch in range(batches):
            callback.on_train_batch_start(trainer, None, None, batch)
            seen.append(optimizer.param_groups[0]["lr"])
    return seen


def test_the_callback_restarts_the_cosine_every_round_and_a_restored_optimiser_goes_on_from_it():
    weights = [torch.nn.Parameter(torch.zeros(2))]
    callback = DAggerCallback(rounds=3, epochs_per_round=2, lr_schedule="cosine")
    seen = _learning_rates(callback, torch.optim.AdamW(weights, lr=0.01), epochs=4, batches=5)
    round_ = [0.01 * 0.5 * (1 + math.cos(math.pi * step / 10)) for step in range(10)]
    assert seen == pytest.approx(round_ + round_)  # two rounds of 2 epochs x 5 batches, the second restarted
    optimizer = torch.optim.AdamW(weights, lr=0.01)
    _learning_rates(callback, optimizer, epochs=1, batches=5)
    restored = torch.optim.AdamW(weights, lr=0.01)
    restored.load_state_dict(optimizer.state_dict())  # a resume: the group's lr is the schedule's last
    trainer = SimpleNamespace(current_epoch=1, num_training_batches=5, optimizers=[restored])
    callback.on_train_batch_start(trainer, None, None, 0)
    assert restored.param_groups[0]["lr"] == pytest.approx(round_[5])  # from --model.lr, not from the last step's
    constant = torch.optim.AdamW(weights, lr=0.01)
    assert set(_learning_rates(DAggerCallback(rounds=3, epochs_per_round=2), constant, 4, 5)) == {0.01}


def test_an_unknown_lr_schedule_and_a_resume_under_another_are_refused():
    with pytest.raises(ValueError, match="Unknown --dagger.lr_schedule 'step'; valid: constant, cosine."):
        DAggerCallback(lr_schedule="step")
    state = DAggerCallback(lr_schedule="cosine").state_dict()
    with pytest.raises(ValueError, match="trained with --dagger.lr_schedule cosine; resume it with that schedule"):
        DAggerCallback().load_state_dict(state)
