"""CarRacing-v3 with track palettes, and ``make_env``.

``make_env(palette="normal")`` gives the same tracks, rewards and frames as
``gym.make("CarRacing-v3")`` for the same seed and actions; the other palettes
change colours only. Every palette keeps the seed's track: colours never draw
from the env's own RNG (which builds the track).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d.car_racing import STATE_H, STATE_W, CarRacing

from dagger_lightning.envs.fast_render import FastRenderMixin
from dagger_lightning.envs.palettes import (
    check_palette,
    check_palettes,
    choose_palette,
    colour_gap,
    palette_colours,
)

ENV_ID = "DaggerLightning/CarRacing-v0"
# gymnasium registers CarRacing-v3 with max_episode_steps=1000.
MAX_EPISODE_STEPS = 1000
FRAME_SHAPE = (STATE_H, STATE_W, 3)  # an observation: uint8 RGB
# Salt that separates the palette generator's stream from the track's; any
# fixed value does, it only has to stay the same so a seed keeps its colours.
_PALETTE_SEED_SALT = 0x9A1E77E
# The same for the draw that picks an episode's palette from a mixture.
_MIXTURE_SEED_SALT = 0x313C7E
RENDERERS = ("fast", "gymnasium")


def palette_generator(seed: int) -> np.random.Generator:
    """The generator that ``reset(seed=seed)`` draws the episode's colours from (``palette_colours``)."""
    return np.random.default_rng([seed, _PALETTE_SEED_SALT])


class PaletteCarRacing(FastRenderMixin, CarRacing):
    """gymnasium's CarRacing with a palette, and optionally without observations.

    ``reset`` reports the episode's palette and how far its road is from the
    background (``info["palette"]``, ``info["colour_gap"]``); ``reset(options=
    {"palette": name})`` drives one episode on another palette.

    Args:
        palette: one of ``PALETTE_NAMES``, or a list of them: each episode's palette
            is then drawn from the list by its seed. Drawn palettes (``random``,
            ``color``, ``color3``) draw new colours at every reset.
        render_observations: when False, ``step`` returns a black frame instead of
            rendering (rendering is ~98% of a step's cost). Physics, rewards and
            termination are unchanged; use it for policies that do not look, such as
            the privileged expert.
        render_mode: gymnasium's ``render_mode`` (``None``, ``"rgb_array"``, ...).
        renderer: ``fast`` (numpy-culled, the same pixels) or ``gymnasium`` (the original code).
        lap_complete_percent: share of tiles that makes a lap (gymnasium's default).
        verbose: gymnasium's verbose flag.
    """

    def __init__(
        self,
        palette: str | Sequence[str] = "normal",
        render_observations: bool = True,
        render_mode: str | None = None,
        renderer: str = "fast",
        lap_complete_percent: float = 0.95,
        verbose: bool = False,
    ) -> None:
        if renderer not in RENDERERS:
            raise ValueError(f"Unknown renderer {renderer!r}; valid renderers: {', '.join(RENDERERS)}.")
        self.renderer = renderer
        self.palettes = check_palettes(palette)
        self.palette = self.palettes[0]  # the current episode's
        self.render_observations = render_observations
        self._palette_rng = np.random.default_rng()
        self._mixture_rng = np.random.default_rng()
        self._blank_frame = np.zeros(FRAME_SHAPE, dtype=np.uint8)
        super().__init__(
            render_mode=render_mode,
            verbose=verbose,
            lap_complete_percent=lap_complete_percent,
            domain_randomize=False,
            continuous=True,
        )

    def _init_colors(self) -> None:
        self.road_color, self.bg_color, self.grass_color = palette_colours(self.palette, self._palette_rng)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._palette_rng = palette_generator(seed)
            self._mixture_rng = np.random.default_rng([seed, _MIXTURE_SEED_SALT])
        chosen = (options or {}).get("palette")
        self.palette = check_palette(chosen) if chosen is not None else choose_palette(self.palettes, self._mixture_rng)
        self._init_colors()
        obs, info = super().reset(seed=seed, options=options)
        info["palette"] = self.palette
        info["colour_gap"] = colour_gap(self.road_color, self.bg_color)
        return obs, info

    def _render(self, mode: str):
        if mode == "state_pixels" and not self.render_observations:
            return self._blank_frame.copy()
        if self.renderer == "fast" and mode in ("state_pixels", "rgb_array"):
            return self._fast_render(mode)
        return super()._render(mode)


# A string entry point, so that the spec serialises (a Minari export records it).
gym.register(id=ENV_ID, entry_point=f"{__name__}:PaletteCarRacing", max_episode_steps=MAX_EPISODE_STEPS)


def make_env(
    palette: str | Sequence[str] = "normal",
    seed: int | None = None,
    *,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    render_observations: bool = True,
    render_mode: str | None = None,
    renderer: str = "fast",
) -> gym.Env:
    """Make CarRacing with continuous actions ``[steer, gas, brake]``.

    Args:
        palette: a name of ``PALETTE_NAMES``, or a list of them (a per-episode mixture).
        seed: if given, the env is reset once with it, so later ``reset()`` calls
            continue a reproducible stream of tracks.
        max_episode_steps: truncation length (gymnasium's CarRacing-v3 uses 1000).
        render_observations: False skips rendering observations (see
            ``PaletteCarRacing``).
        render_mode: gymnasium's ``render_mode``, e.g. ``"rgb_array"`` for videos.
        renderer: ``fast`` (default; bit-identical frames) or ``gymnasium``.
    """
    palette = check_palettes(palette)
    if max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be at least 1, got {max_episode_steps}.")
    env = gym.make(
        ENV_ID,
        palette=palette,
        render_observations=render_observations,
        render_mode=render_mode,
        renderer=renderer,
        max_episode_steps=max_episode_steps,
    )
    if seed is not None:
        env.reset(seed=seed)
    return env
