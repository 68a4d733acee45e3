"""Several trained policies driving as one (``evaluate --ckpt_path A.ckpt B.ckpt ...``).

The learners of one recipe leave the road on different tracks depending on their
training draw (docs/results/robust.md), so their combined prediction is worth
measuring: an ensemble over training seeds, or over the rounds of one run (a
snapshot ensemble, from ``--dagger.keep_rounds``).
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
