"""Several trained policies driving as one (``evaluate --ckpt_path A.ckpt B.ckpt ...``), and
one run's rounds averaged into one network (``mean_state``, ``--dagger.average_rounds``).

The learners of one recipe leave the road on different tracks depending on their
training draw (docs/results/robust.md), so their combined prediction is worth
measuring: an ensemble over training seeds, or over the rounds of one run (a
snapshot ensemble, from ``--dagger.keep_rounds``). A run's rounds warm-start from each
other, so their weights can also be averaged (as stochastic weight averaging does over
epochs): one forward pass a frame instead of one per member.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dagger_lightning.models.base import reads_steering_classes


class EnsemblePolicy:
    """Trained policies acting as one.

    Classification members are combined as the heads of ``--model.ensemble`` are: per
    action head, the mean of the members' log-probabilities, read by the first member's
    steering decode. Regression members (PilotNet) average their actions. The members
    must share one action set; ``train``/``eval`` and ``training`` apply to every member.
    """

    def __init__(self, members: Sequence[torch.nn.Module]) -> None:
        members = list(members)
        if len(members) < 2:
            raise ValueError(f"An ensemble needs at least 2 policies, got {len(members)}.")
        if any(hasattr(m, "act_at") for m in members):
            raise ValueError("A forward-training checkpoint acts by the step and cannot join an ensemble.")
        sets = {m.action_set for m in members}
        if len(sets) > 1:
            raise ValueError(
                f"An ensemble's checkpoints must share one action set, got {len(sets)}: {sorted(map(str, sets))}."
            )
        kinds = {reads_steering_classes(m) for m in members}
        if len(kinds) > 1:
            raise ValueError("An ensemble cannot mix classification policies with PilotNet's regression.")
        decodes = {m.steering_decode for m in members} if kinds == {True} else set()
        if len(decodes) > 1:
            raise ValueError(
                f"An ensemble's checkpoints read their steering differently ({', '.join(sorted(decodes))}); "
                "choose one with --steering_decode."
            )
        self.members = members
        self.action_set = members[0].action_set
        self.classifies = kinds.pop()

    @property
    def training(self) -> bool:
        return any(m.training for m in self.members)

    def train(self, mode: bool = True) -> EnsemblePolicy:
        for m in self.members:
            m.train(mode)
        return self

    def eval(self) -> EnsemblePolicy:
        return self.train(False)

    @property
    def device(self) -> torch.device:
        return self.members[0].device

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Env-native frames uint8 ``[B, 96, 96, 3]`` -> CarRacing actions float32 ``[B, 3]``."""
        if not self.classifies:
            return np.mean([m.act(obs) for m in self.members], axis=0, dtype=np.float32)
        per_member = [m.log_probabilities(obs) for m in self.members]
        mean = [torch.stack(heads).mean(dim=0) for heads in zip(*per_member)]
        return self.members[0]._actions(mean)


def mean_state(states: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of state dicts of one architecture: weights and floating buffers
    (batch-norm statistics, averaged like the weights rather than measured again on the data,
    as SWA's ``update_bn`` would) averaged; integer buffers (batch norm's step count) the last's.

    By hand, not ``torch.optim.swa_utils.AveragedModel``: that keeps a deep copy of the module
    (a LightningModule, its trainer and metrics with it) and updates it in memory, where a
    DAgger run's rounds are averaged from the round checkpoints it wrote, which a resumed run
    finds again on disk.
    """
    if len(states) < 2:
        raise ValueError(f"Averaging needs at least 2 state dicts, got {len(states)}.")
    keys = [list(s) for s in states]
    if any(k != keys[-1] for k in keys):
        raise ValueError("The state dicts to average hold different entries: give one architecture's.")
    return {
        key: torch.stack([s[key] for s in states]).mean(dim=0) if value.is_floating_point() else value
        for key, value in states[-1].items()
    }
