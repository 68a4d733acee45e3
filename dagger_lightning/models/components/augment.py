"""Training-time augmentations of float frames ``[B, 3, H, W]`` in [0, 1], chosen by name.

``--model.augment [jitter, netrand]`` composes them in the order given. They run
on the model's device in training only (``model_step`` with stage ``train``);
evaluation, validation and the expert's labels never see them. kornia supplies
the photometric and geometric ones; the random convolution is a few lines of
``conv2d`` (kornia has none).

- ``jitter``: brightness, contrast, saturation and hue jitter (kornia ColorJitter).
- ``grayscale``: a random share of frames turned grey (kornia RandomGrayscale).
- ``netrand``: Lee et al., ICLR 2020 ("Network Randomization"): each batch draws a
  fresh 3x3 convolution, 3 -> 3 channels, applied to a random share of the frames.
- ``shift``: DrQ/RAD's random shift: pad by replication, crop back at a random offset.
"""

from __future__ import annotations

from collections.abc import Sequence

import kornia.augmentation as K
import torch
import torch.nn.functional as F
from torch import nn

# Strengths. Jitter: kornia's ColorJitter ranges; hue 0.5 turns the hue wheel by up to
# +-180 degrees, so a grey road may come out any colour (the test palettes recolour it).
_JITTER = {"brightness": 0.4, "contrast": 0.4, "saturation": 0.5, "hue": 0.5}
_JITTER_P = 0.8
# RAD used p=0.2-0.3 for grayscale; netrand kept a share of frames clean (Lee et al. 2020, alpha).
_GRAYSCALE_P = 0.3
_NETRAND_P = 0.5
# DrQ pads 4 pixels at 84x84: about 5% of the side, at whatever size the frames have.
_SHIFT_PAD_SHARE = 4 / 84


class RandomConvolution(nn.Module):
    """Network randomisation: a 3x3 conv with fresh Xavier-normal weights each call.

    Frames outside the random share pass unchanged; the output is clamped to [0, 1]
    so the model's own normalisation sees the usual range.
    """

    def __init__(self, p: float = _NETRAND_P) -> None:
        super().__init__()
        self.p = p

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        weight = torch.empty(3, 3, 3, 3, device=frames.device, dtype=frames.dtype)
        nn.init.xavier_normal_(weight)
        mixed = F.conv2d(frames, weight, padding=1).clamp_(0.0, 1.0)
        pick = torch.rand(frames.shape[0], 1, 1, 1, device=frames.device) < self.p
        return torch.where(pick, mixed, frames)


class RandomShift(nn.Module):
    """DrQ's random shift: replicate-pad by ~5% of the side, crop a random window of the input's size."""

    def __init__(self) -> None:
        super().__init__()
        self._crops: dict[tuple[int, int], nn.Module] = {}  # one kornia crop per frame size, built once

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        size = tuple(frames.shape[-2:])
        if size not in self._crops:
            pad = max(1, round(_SHIFT_PAD_SHARE * size[0]))
            self._crops[size] = K.RandomCrop(size, padding=pad, padding_mode="replicate")
        return self._crops[size](frames)


AUGMENTATIONS = {
    "jitter": lambda: K.ColorJitter(**_JITTER, p=_JITTER_P),
    "grayscale": lambda: K.RandomGrayscale(p=_GRAYSCALE_P),
    "netrand": RandomConvolution,
    "shift": RandomShift,
}


def check_augmentations(names: Sequence[str]) -> tuple[str, ...]:
    """The names, checked: each known and given once."""
    names = (names,) if isinstance(names, str) else tuple(names)
    for name in names:
        if name not in AUGMENTATIONS:
            raise ValueError(f"Unknown augmentation {name!r}; valid augmentations: {', '.join(AUGMENTATIONS)}.")
    if len(set(names)) != len(names):
        raise ValueError(f"Augmentation list {list(names)} names one twice; name each once.")
    return names


def build_augmentation(names: Sequence[str]) -> nn.Module:
    """The named augmentations in order, as one module (identity for an empty list)."""
    return nn.Sequential(*(AUGMENTATIONS[name]() for name in check_augmentations(names)))
