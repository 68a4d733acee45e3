"""Environments: CarRacing-v3 with the paper's track palettes."""

from dagger_lightning.envs.car_racing import (
    ENV_ID,
    FRAME_SHAPE,
    MAX_EPISODE_STEPS,
    PaletteCarRacing,
    make_env,
)
from dagger_lightning.envs.palettes import (
    PALETTE_NAMES,
    PALETTES,
    TEST_PALETTES,
    Palette,
    check_palette,
)

__all__ = [
    "ENV_ID",
    "FRAME_SHAPE",
    "MAX_EPISODE_STEPS",
    "PALETTES",
    "PALETTE_NAMES",
    "TEST_PALETTES",
    "Palette",
    "PaletteCarRacing",
    "check_palette",
    "make_env",
]
