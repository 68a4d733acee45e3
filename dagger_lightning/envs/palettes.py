"""Track palettes: the colours of road, background and grass.

The paper tests robustness by re-colouring the road ("green", "purple" and
"blue" tracks) while the track geometry stays the same. ``random`` is
gymnasium's domain randomisation (the same distributions as
``CarRacing-v3(domain_randomize=True)``), but drawn from a generator of its own
so that the seed still decides the track: palettes compare over the same tracks.
``color`` and ``color3`` are the public colour-shift benchmark's perturbations
(google/brain-tokyo-workshop, CarRacingExtension): gym 0.x's float colours plus
one scalar, or one 3-vector, from U(-0.2, 0.2) per episode. ``lowcontrast`` is
a training palette: ``random`` restricted to its hardest draws, a road near its
background (``draw_low_contrast_colours``), so that a mixture can show the learner
more of the tracks it loses; ``--palette all`` (``TEST_PALETTES``) leaves it out.

A training run may name several palettes (``[normal, random]``): each
episode's palette is then drawn from the list by its seed (``choose_palette``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import astuple, dataclass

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
COLOR, COLOR3 = "color", "color3"
LOW_CONTRAST = "lowcontrast"
# The palettes that evaluation's ``all``, sweeps and the report's tables test on.
TEST_PALETTES: tuple[str, ...] = (*PALETTES, RANDOM, COLOR, COLOR3)
# Every valid name: the test palettes and the training-only ``lowcontrast``.
PALETTE_NAMES: tuple[str, ...] = (*TEST_PALETTES, LOW_CONTRAST)

# gymnasium 1.4 CarRacing._reinit_colors: road and background uniform in
# [0, 210) per channel, grass = background + 20 in one random channel.
_RANDOM_COLOUR_HIGH = 210.0
_RANDOM_GRASS_OFFSET = 20.0
# ``lowcontrast`` keeps the random draws whose road is within this of the background
# in every channel (the lowest 12% of draws by colour_gap), or within
# _LOW_LUMINANCE_GAP in luminance (the lowest 11%): about 1 draw in 5 of ``random``.
# The thresholds are those shares of gymnasium's distribution (measured 2026-12-21 over
# 200,000 draws), not read off any evaluation's tracks.
_LOW_CONTRAST_GAP = 60.0
_LOW_LUMINANCE_GAP = 8.0
# ITU-R BT.601 luma weights, RGB.
_LUMA = np.array([0.299, 0.587, 0.114])


# CarRacingExtension's shift: U(-0.2, 0.2) on colours in [0, 1], i.e. +-51 on 0..255.
_SHIFT_LIMIT = 0.2 * 255.0
# Road and background closer than this in every channel read as "ambiguous" in
# evaluation: about 2% of gymnasium's random draws (docs/design.md, measured 2026-12).
AMBIGUOUS_GAP = 30.0


def check_palette(name: str) -> str:
    """Return ``name`` if it is a palette, else raise ``ValueError`` listing them."""
    if name not in PALETTE_NAMES:
        raise ValueError(f"Unknown palette {name!r}; valid palettes are: {', '.join(PALETTE_NAMES)}.")
    return name


def check_palettes(spec: str | Sequence[str], distinct: bool = False) -> tuple[str, ...]:
    """One palette name or a list of them -> a tuple of checked names.

    A training mixture may name a palette more than once: ``[normal, random, random]``
    draws random colours for two episodes in three. ``distinct`` refuses that, for lists
    whose palettes are each reported on their own (validation).
    """
    names = (spec,) if isinstance(spec, str) else tuple(spec)
    if not names:
        raise ValueError(
            f"A palette list must name at least one palette; valid palettes are: {', '.join(PALETTE_NAMES)}."
        )
    if distinct and len(set(names)) != len(names):
        raise ValueError(f"Palette list {list(names)} names a palette twice; name each once.")
    return tuple(check_palette(name) for name in names)


def choose_palette(names: Sequence[str], rng: np.random.Generator) -> str:
    """The palette of one episode of a mixture: uniform over ``names``, so a name given twice weighs twice."""
    return names[int(rng.integers(len(names)))]


def palette_colours(name: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(road, background, grass) of palette ``name``; drawn palettes draw from ``rng``."""
    if name == RANDOM:
        return draw_random_colours(rng)
    if name == LOW_CONTRAST:
        return draw_low_contrast_colours(rng)
    if name in (COLOR, COLOR3):
        return draw_shifted_colours(rng, channels=1 if name == COLOR else 3)
    colours = PALETTES[name]
    return np.array(colours.road), np.array(colours.background), np.array(colours.grass)


def draw_shifted_colours(rng: np.random.Generator, channels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CarRacingExtension's Color (``channels=1``) and Color3 (``channels=3``).

    One shift, a scalar or an RGB vector from U(-0.2, 0.2), is added to road,
    background and grass alike, and the result clipped to the valid range.
    """
    shift = rng.uniform(-_SHIFT_LIMIT, _SHIFT_LIMIT, size=channels)
    return tuple(np.clip(np.array(base, dtype=np.float64) + shift, 0.0, 255.0) for base in astuple(PALETTES["normal"]))


def colour_gap(road: np.ndarray, background: np.ndarray) -> float:
    """The largest per-channel difference between road and background (0..255)."""
    return float(np.abs(np.asarray(road, dtype=np.float64) - np.asarray(background, dtype=np.float64)).max())


def draw_random_colours(
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw (road, background, grass) as gymnasium's domain randomisation does."""
    road = rng.uniform(0, _RANDOM_COLOUR_HIGH, size=3)
    background = rng.uniform(0, _RANDOM_COLOUR_HIGH, size=3)
    grass = np.copy(background)
    grass[rng.integers(3)] += _RANDOM_GRASS_OFFSET
    return road, background, grass


def is_low_contrast(road: np.ndarray, background: np.ndarray) -> bool:
    """True where the road is near its background per channel or in luminance (``lowcontrast``'s test)."""
    luminance_gap = abs(float(_LUMA @ (np.asarray(road, dtype=np.float64) - np.asarray(background, dtype=np.float64))))
    return colour_gap(road, background) < _LOW_CONTRAST_GAP or luminance_gap < _LOW_LUMINANCE_GAP


def draw_low_contrast_colours(
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gymnasium's random colours conditioned on ``is_low_contrast``: drawn until one passes.

    One draw in five passes, so the loop ends after five on average; the episode's own
    generator decides every draw, which keeps the palette a function of the seed.
    """
    while True:
        road, background, grass = draw_random_colours(rng)
        if is_low_contrast(road, background):
            return road, background, grass
