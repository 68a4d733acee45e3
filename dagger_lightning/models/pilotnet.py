"""PilotNet (NVIDIA DAVE-2) baseline: regression to continuous actions.

Convolutions 24/36/48 5x5 stride 2 and 64/64 3x3, fully connected 100-50-10,
then the action: steer through tanh, gas and brake through a sigmoid. Trained
with mean squared error on the expert's continuous action, as the paper's CARLA
baseline was. At 96x96 input the maps go 96 -> 46 -> 21 -> 9 -> 7 -> 5.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dagger_lightning.models.base import FRAME_SIZE, PolicyModule, evaluating, frame_by_frame
from dagger_lightning.models.components.trunks import PilotNetTrunk


class PilotNetPolicy(PolicyModule):
    """DAVE-2 regression policy.

    Args:
        **kwargs: the shared ``PolicyModule`` arguments; ``input_size`` defaults to 96
            here (PilotNet's 5x5 stride-2 stack needs the resolution), and in
            steering-only mode it regresses the steering alone.
    """

    def __init__(self, input_size: int = FRAME_SIZE, **kwargs) -> None:
        super().__init__(input_size=input_size, **kwargs)
        if self.ensemble_size > 1:
            raise ValueError(
                f"PilotNetPolicy regresses one action and has no ensemble; got --model.ensemble {self.ensemble_size} "
                "(ensembles are for FeedForwardPolicy, RecurrentPolicy, AttentionPolicy, RecurrentAttentionPolicy)."
            )
        if self.hparams.consistency > 0:
            raise ValueError(
                f"PilotNetPolicy trains without a consistency loss; got --model.consistency {self.hparams.consistency} "
                "(it is for FeedForwardPolicy, RecurrentPolicy, AttentionPolicy, RecurrentAttentionPolicy)."
            )
        self.trunk = PilotNetTrunk()
        # DAVE-2's 100-50-10 stack, a regression head: no classification heads, class counts or accuracies.
        features = self._feature_size()
        self.head = nn.Sequential(
            nn.Dropout(self.hparams.dropout),
            nn.Linear(features, 100),
            nn.ReLU(inplace=True),
            nn.Linear(100, 50),
            nn.ReLU(inplace=True),
            nn.Linear(50, 10),
            nn.ReLU(inplace=True),
            nn.Linear(10, self.output_size),
        )
        self._finish_build()

    @property
    def output_size(self) -> int:
        return 3 if self.action_set.predicts_pedals else 1

    def _logits(self, frames: torch.Tensor) -> list[torch.Tensor]:
        """Frames -> ``[actions]``: ``[B, 3]`` (or ``[B, 1]`` steering-only) inside the action box.

        One tensor in a list, as every policy's ``forward`` returns; ``compile`` wraps this too.
        """
        raw = self.head(self.features(self.preprocess(frames)))
        steer = torch.tanh(raw[:, :1])
        if raw.shape[1] == 1:
            return [steer]
        return [torch.cat([steer, torch.sigmoid(raw[:, 1:])], dim=1)]

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        with evaluating(self):
            out = frame_by_frame(self, self.env_frames(obs))[0].cpu().numpy()
        actions = np.zeros((len(out), 3), dtype=np.float32)
        actions[:, : out.shape[1]] = out
        return actions

    def model_step(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        pred = self(self.batch_frames(batch, stage))[0]
        target = batch["actions"][:, : pred.shape[1]]
        loss = F.mse_loss(pred, target)
        self.log_loss(stage, loss)
        self.log(
            f"{stage}/mae_steer",
            (pred[:, 0] - target[:, 0]).abs().mean(),
            on_step=False,
            on_epoch=True,
        )
        return loss
