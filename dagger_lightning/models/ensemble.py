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
from contextlib import ExitStack

import numpy as np
import torch

from dagger_lightning.models.base import PolicyModule, evaluating, frame_by_frame, reads_steering_classes
from dagger_lightning.models.components.trunks import ConvTrunk, grouped_trunks

# What a member's input depends on: members that agree on these preprocess a frame alike.
_INPUT_SETTINGS = ("input_size", "normalize", "channels_last")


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
        self._stack = None  # grouped_trunks of the members' trunks, built on first use (``_groupable``)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_stack": None}  # env workers rebuild it from the members they get

    def _groupable(self) -> bool:
        """Whether the members are one-trunk ConvTrunk policies that read a frame alike, so that their
        trunks can run as one grouped stack (``grouped_trunks``, as ``--model.ensemble_trunks`` does)."""
        first = self.members[0]
        return self.classifies and all(
            isinstance(m, PolicyModule)
            and type(m).features is PolicyModule.features
            and type(m.trunk) is ConvTrunk
            and not hasattr(m, "ensemble_trunks")
            and not hasattr(m, "ensemble_heads")
            and not m.test_draws
            and not m.hparams.get("compile")
            and m.device.type == "cpu"
            and all(m.hparams.get(k) == first.hparams.get(k) for k in _INPUT_SETTINGS)
            for m in self.members
        )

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
        per_member = self._grouped(obs) if self._groupable() else [m.log_probabilities(obs) for m in self.members]
        mean = [torch.stack(heads).mean(dim=0) for heads in zip(*per_member)]
        return self.members[0]._actions(mean)

    def _grouped(self, obs: np.ndarray) -> list[list[torch.Tensor]]:
        """Per member, what its ``log_probabilities`` gives, with the trunks run as one grouped stack,
        each frame alone (``frame_by_frame``). The features differ from the members' own by ~5e-7."""
        first = self.members[0]
        with ExitStack() as stack:
            for m in self.members:
                stack.enter_context(evaluating(m))
            if self._stack is None:  # the members do not train while they drive
                self._stack = grouped_trunks([m.trunk for m in self.members])
            sizes = list(self.action_set.head_sizes)

            def per_member(frames: torch.Tensor) -> list[list[torch.Tensor]]:
                parts = self._stack(first.preprocess(frames)).chunk(len(self.members), dim=1)
                return [
                    [head.log_softmax(dim=1) for head in torch.split(m.head(torch.flatten(f, 1)), sizes, dim=1)]
                    for m, f in zip(self.members, parts, strict=True)
                ]

            return frame_by_frame(per_member, first.env_frames(obs))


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
