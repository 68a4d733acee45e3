"""CNN with additive attention gates, and its recurrent variant.

The deepest feature map is the gating signal g. Two gates weigh the finer maps
of the second and third convolution by alpha(x, g) in [0, 1] per pixel. The head
sees the global features (g, flattened) concatenated with each gate's attended
features pooled over space (sum of alpha * x over the sum of alpha, a soft
region-of-interest average).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dagger_lightning.models.base import PolicyModule, evaluating
from dagger_lightning.models.components.trunks import CHANNELS, AttentionTrunk


class AttentionPolicy(PolicyModule):
    """CNN policy with attention gates: ``AttentionTrunk`` under the classification heads.

    Args:
        channels: output channels of the four stride-2 convolutions.
        attention_channels: width of each gate's hidden layer.
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    recurrent = False

    def __init__(
        self,
        channels: tuple[int, int, int, int] = CHANNELS,
        attention_channels: int = 32,
        recurrent_steps: int = 0,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if self.recurrent and recurrent_steps < 1:
            raise ValueError(f"recurrent_steps must be at least 1, got {recurrent_steps}.")
        self.trunk = AttentionTrunk(channels, attention_channels, recurrent_steps if self.recurrent else 0)
        self._build_head()
        self._register_load_state_dict_pre_hook(_trunk_keys_of_old_checkpoints)

    @torch.no_grad()
    def attention_maps(self, frames: torch.Tensor) -> torch.Tensor:
        """Attention coefficients ``[B, gates, H, W]`` in [0, 1] on the frames' own grid."""
        size = frames.shape[1:3] if frames.dtype == torch.uint8 else frames.shape[-2:]
        with evaluating(self):
            _, _, alphas = self.trunk.maps(self.preprocess(frames))
        return torch.cat(
            [F.interpolate(alpha, size=tuple(size), mode="bilinear", align_corners=False) for alpha in alphas],
            dim=1,
        ).clamp_(0.0, 1.0)


# Checkpoints written before the trunk was its own module (2026-12-16) keep these at the top.
_OLD_TRUNK_KEYS = ("stem.", "stage2.", "stage3.", "stage4.", "gates.")


def _trunk_keys_of_old_checkpoints(state_dict, prefix, *args) -> None:
    """Move an older checkpoint's ``stem.``/``stage*.``/``gates.`` weights under ``trunk.``."""
    for key in [k for k in state_dict if k.startswith(tuple(prefix + p for p in _OLD_TRUNK_KEYS))]:
        state_dict[prefix + "trunk." + key[len(prefix) :]] = state_dict.pop(key)


class RecurrentAttentionPolicy(AttentionPolicy):
    """Recurrent CNN with attention gates: RCLs in the trunk, gates on top.

    Args:
        channels: output channels of the four stride-2 convolutions.
        attention_channels: width of each gate's hidden layer.
        recurrent_steps: T, recurrent iterations of each RCL (the paper used 4).
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    recurrent = True

    def __init__(
        self,
        channels: tuple[int, int, int, int] = CHANNELS,
        attention_channels: int = 32,
        recurrent_steps: int = 4,
        **kwargs,
    ) -> None:
        super().__init__(channels, attention_channels, recurrent_steps, **kwargs)
