"""Track palettes: the colours of road, background and grass.

The paper tests robustness by re-colouring the road ("green", "purple" and
"blue" tracks) while the track geometry stays the same. ``random`` is
gymnasium's domain randomisation (the same distributions as
``CarRacing-v3(domain_randomize=True)``), but drawn from a generator of its own
so that the seed still decides the track: palettes compare over the same tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Palette:
    """Colours of one palette, RGB 0..255.

    Attributes:
        road: road tile colour (gymnasium adds 0, 2.55 or 5.1 per tile).
        background: the playfield's base colour.
        grass: the checkered grass patches drawn over the background.
    """

    road: tuple[int, int, int]
    background: tuple[int, int, int]
    grass: tuple[int, int, int]


# gymnasium 1.4 car_racing.py, CarRacing._init_colors (domain_randomize=False).
_GYM_ROAD = (102, 102, 102)
_GYM_BACKGROUND = (102, 204, 102)
_GYM_GRASS = (102, 230, 102)

PALETTES: dict[str, Palette] = {
    "normal": Palette(_GYM_ROAD, _GYM_BACKGROUND, _GYM_GRASS),
    # The paper's re-coloured test tracks change the road only. The values are
    # ours (the paper gives none): far from grey and from each other, and the
    # green road stays darker than the green grass so the edge remains visible.
    "green": Palette((20, 120, 20), _GYM_BACKGROUND, _GYM_GRASS),
    "purple": Palette((128, 40, 160), _GYM_BACKGROUND, _GYM_GRASS),
    "blue": Palette((30, 60, 200), _GYM_BACKGROUND, _GYM_GRASS),
}
RANDOM = "random"
PALETTE_NAMES: tuple[str, ...] = (*PALETTES, RANDOM)

# gymnasium 1.4 CarRacing._reinit_colors: road and background uniform in
# [0, 210) per channel, grass = background + 20 in one random channel.
_RANDOM_COLOUR_HIGH = 210.0
_RANDOM_GRASS_OFFSET = 20.0


def check_palette(name: str) -> str:
    """Return ``name`` if it is a palette, else raise ``ValueError`` listing them."""
    if name not in PALETTE_NAMES:
        raise ValueError(f"Unknown palette {name!r}; valid palettes are: {', '.join(PALETTE_NAMES)}.")
    return name


def draw_random_colours(
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw (road, background, grass) as gymnasium's domain randomisation does."""
    road = rng.uniform(0, _RANDOM_COLOUR_HIGH, size=3)
    background = rng.uniform(0, _RANDOM_COLOUR_HIGH, size=3)
    grass = np.copy(background)
    grass[rng.integers(3)] += _RANDOM_GRASS_OFFSET
    return road, background, grass
