"""An exponential moving average of the learner's weights along the optimiser's path (``--dagger.ema_decay``).

DAgger's rounds warm-start from each other at a constant learning rate, so the weights a round ends on are one
noisy point of the optimiser's path; the average of the last few hundred steps' weights is a calmer policy.
It is the policy: the DAgger callback swaps it into the module for the rollouts it collects and validates with,
and every checkpoint's ``state_dict`` holds it (so ``evaluate``, ``ensemble`` and ``export`` read it as they
read any policy), with the weights the optimiser trains under :data:`TRAINING_WEIGHTS` for a resumed run.

Written here, not taken from Lightning's ``EMAWeightAveraging``: that one swaps the average in only around
Lightning's own validation loop, while DAgger validates and collects in ``on_train_epoch_end``, and neither it
nor ``torch.optim.swa_utils`` warms the decay up, which matters when the first round trains from random weights
for a few hundred steps only.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn

# The checkpoint key of the weights the optimiser trains (its state_dict is the average's).
TRAINING_WEIGHTS = "dagger_training_state_dict"


def check_decay(decay: float) -> None:
    if not 0.0 <= decay < 1.0:
        raise ValueError(
            f"--dagger.ema_decay must be 0 (off) or in (0, 1), e.g. 0.999 (an average over about 1000 steps), "
            f"got {decay}."
        )


class WeightEMA:
    """ema <- d * ema + (1 - d) * weights after each optimiser step, with d = min(decay, (1 + n) / (10 + n))
    at the n-th update (TensorFlow's ``ExponentialMovingAverage`` with ``num_updates``): the first updates follow
    the weights closely, so a short first round is not averaged with its random initialisation.

    Float tensors of the module's ``state_dict`` are averaged (batch-norm statistics included); integer ones
    (``num_batches_tracked``) are copied.
    """

    def __init__(self, decay: float) -> None:
        check_decay(decay)
        self.decay = float(decay)
        self.updates = 0
        self.average: dict[str, torch.Tensor] | None = None  # None until the first update
        self.swapped = False

    def decay_at(self, update: int) -> float:
        """The decay of the ``update``-th update (0 for the first: the average starts as the weights)."""
        return min(self.decay, (1.0 + update) / (10.0 + update)) if update else 0.0

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        if self.swapped:
            raise RuntimeError("The weight average cannot be updated while it is swapped into the module.")
        current = module.state_dict()
        if self.average is None:
            self.average = {name: tensor.detach().clone() for name, tensor in current.items()}
        else:
            weight = 1.0 - self.decay_at(self.updates)
            for name, tensor in current.items():
                if tensor.is_floating_point():
                    self.average[name].lerp_(tensor, weight)
                else:
                    self.average[name].copy_(tensor)
        self.updates += 1

    @contextmanager
    def swapped_in(self, module: nn.Module) -> Iterator[None]:
        """The average in the module's tensors for the block (the training weights wait in its place)."""
        if self.average is None or self.swapped:  # nothing averaged yet, or already in
            yield
            return
        self.swap(module)
        try:
            yield
        finally:
            self.swap(module)

    @torch.no_grad()
    def swap(self, module: nn.Module) -> None:
        """The average into the module and the module's weights into the average, or back."""
        for name, tensor in module.state_dict().items():
            held = tensor.clone()
            tensor.copy_(self.average[name])
            self.average[name].copy_(held)
        self.swapped = not self.swapped

    def policy_and_training(self, module_state: dict[str, torch.Tensor]):
        """The average's and the optimiser's weights, given the module's ``state_dict`` now: the tensors
        themselves, not copies, as Lightning's checkpoint holds the module's (it is written before they move)."""
        assert self.average is not None
        return (module_state, self.average) if self.swapped else (self.average, module_state)

    def load(self, policy: dict[str, torch.Tensor], module: nn.Module) -> None:
        """The average from a checkpoint's ``state_dict``, on the module's devices."""
        self.average = {name: policy[name].to(tensor.device, copy=True) for name, tensor in module.state_dict().items()}
        self.swapped = False
