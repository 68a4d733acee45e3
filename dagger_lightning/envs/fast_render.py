"""A faster CarRacing renderer that draws the same pixels as gymnasium's.

gymnasium's ``_render_road`` rotates and translates ~730 polygons one vertex at
a time in Python (``pygame.math.Vector2.rotate_rad``) and tests each against the
screen before drawing it; ``_render`` also builds a new font every frame. Here
the vertices of the grass and road polygons are stacked once per track and
transformed and culled with numpy, the font is built once and the reward text is
re-rendered only when it changes. The visible polygons are drawn with the same
gfxdraw calls, in the same order, with the same float coordinates, so frames
are bit-identical (``tests/test_fast_render.py`` checks whole episodes).

Exactness traps (DESIGN.md): pygame's ``rotate_rad`` reduces the angle with
``fmod(2 pi)`` and snaps angles within 1e-6 of a multiple of 90 degrees to exact
rotations — ``_rotation`` reproduces both; and the contact listener rewrites a
tile's colour when a wheel first touches it, so colours are read live from the
same objects gymnasium draws from, never copied.

No library draws CarRacing faster with identical output, hence this module.
"""

from __future__ import annotations

import math

import numpy as np
import pygame
from gymnasium.envs.box2d.car_racing import (
    GRASS_DIM,
    MAX_SHAPE_DIM,
    PLAYFIELD,
    SCALE,
    STATE_H,
    STATE_W,
    VIDEO_H,
    VIDEO_W,
    WINDOW_H,
    WINDOW_W,
    ZOOM,
)
from pygame import gfxdraw

# pygame-ce's VECTOR_EPSILON: angles this close to k * 90 degrees rotate exactly.
_PYGAME_VECTOR_EPSILON = 1e-6
_TWO_PI = 2.0 * math.pi
_HALF_PI = math.pi / 2.0


def _rotation(angle: float) -> tuple[float, float, int | None]:
    """(cos, sin, quarter) as pygame's ``Vector2.rotate_rad`` computes them.

    ``quarter`` is 0-3 when pygame would special-case an exact 90-degree rotation.
    """
    angle = math.fmod(angle, _TWO_PI)
    if angle < 0:
        angle += _TWO_PI
    eps = _PYGAME_VECTOR_EPSILON
    if math.fmod(angle + eps, _HALF_PI) < 2 * eps:
        return 0.0, 0.0, int((angle + eps) / _HALF_PI) % 4
    return math.cos(angle), math.sin(angle), None


def transform(points: np.ndarray, angle: float, zoom: float, translation) -> np.ndarray:
    """Rotate by ``angle``, scale by ``zoom`` and translate, exactly as gymnasium does per vertex."""
    x, y = points[..., 0], points[..., 1]
    cos, sin, quarter = _rotation(angle)
    if quarter is None:
        rx, ry = cos * x - sin * y, sin * x + cos * y
    else:
        rx, ry = ((x, y), (-y, x), (-x, -y), (y, -x))[quarter]
    return np.stack([rx * zoom + translation[0], ry * zoom + translation[1]], axis=-1)


def _grass_polygons() -> np.ndarray:
    """(400, 4, 2) grass patches in gymnasium's order (``_render_road``)."""
    polys = []
    for x in range(-20, 20, 2):
        for y in range(-20, 20, 2):
            polys.append(
                [
                    (GRASS_DIM * x + GRASS_DIM, GRASS_DIM * y + 0),
                    (GRASS_DIM * x + 0, GRASS_DIM * y + 0),
                    (GRASS_DIM * x + 0, GRASS_DIM * y + GRASS_DIM),
                    (GRASS_DIM * x + GRASS_DIM, GRASS_DIM * y + GRASS_DIM),
                ]
            )
    return np.array(polys, dtype=np.float64)


_GRASS = _grass_polygons()
_GRASS_CENTRES = _GRASS.mean(axis=1)
# Farthest surface pixel from the camera's anchor (W/2, H/4), plus a patch's
# half diagonal: patches farther than this (in pixels) from the car cannot touch
# the surface, so the exact cull below runs on the few near ones only.
_SURFACE_REACH = math.hypot(WINDOW_W / 2, WINDOW_H * 3 / 4) + GRASS_DIM * math.sqrt(2) * ZOOM * SCALE
_FIELD = np.array(
    [(PLAYFIELD, PLAYFIELD), (PLAYFIELD, -PLAYFIELD), (-PLAYFIELD, -PLAYFIELD), (-PLAYFIELD, PLAYFIELD)],
    dtype=np.float64,
)


# A polygon whose bounding box misses the surface by more than this (pixels;
# anti-aliased edges reach one pixel out) draws nothing, so skipping it leaves the
# frame unchanged.
_DRAW_MARGIN = 2.0


def _visible(screen_polys: np.ndarray) -> np.ndarray:
    """Polygons gymnasium draws (any vertex inside the screen grown by MAX_SHAPE_DIM)
    that also touch the surface itself: the others change no pixel."""
    x, y = screen_polys[..., 0], screen_polys[..., 1]
    inside = (-MAX_SHAPE_DIM <= x) & (x <= WINDOW_W + MAX_SHAPE_DIM)
    inside &= (-MAX_SHAPE_DIM <= y) & (y <= WINDOW_H + MAX_SHAPE_DIM)
    touches = (x.max(axis=-1) >= -_DRAW_MARGIN) & (x.min(axis=-1) <= WINDOW_W + _DRAW_MARGIN)
    touches &= (y.max(axis=-1) >= -_DRAW_MARGIN) & (y.min(axis=-1) <= WINDOW_H + _DRAW_MARGIN)
    return inside.any(axis=-1) & touches


_SURFACE_CORNERS = np.array(
    [(-_DRAW_MARGIN, -_DRAW_MARGIN), (WINDOW_W + _DRAW_MARGIN, -_DRAW_MARGIN),
     (WINDOW_W + _DRAW_MARGIN, WINDOW_H + _DRAW_MARGIN), (-_DRAW_MARGIN, WINDOW_H + _DRAW_MARGIN)]
)  # fmt: skip


def _covers_surface(quad: np.ndarray) -> bool:
    """True if the convex quad holds the whole surface (plus the margin) inside it."""
    edges = np.roll(quad, -1, axis=0) - quad
    rel = _SURFACE_CORNERS[:, None, :] - quad[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return bool(np.all(cross > 0) or np.all(cross < 0))


class FastRenderMixin:
    """The fast, identical counterparts of CarRacing's ``_render`` and ``_render_road``."""

    _road_cache_key: tuple | None = None
    _road_vertices: np.ndarray | None = None
    _font = None
    _canvas: pygame.Surface | None = None
    _text_cache: tuple[str, pygame.Surface] | None = None

    def _road_arrays(self) -> np.ndarray:
        """(P, 4, 2) vertices of the track's polygons, stacked once per track."""
        key = (id(self.road_poly), len(self.road_poly))
        if key != self._road_cache_key:
            self._road_vertices = np.array([poly for poly, _ in self.road_poly], dtype=np.float64)
            self._road_cache_key = key
        return self._road_vertices

    def _fast_render_road(self, zoom, translation, angle):
        surf = self.surf
        field = transform(_FIELD, angle, zoom, translation)
        if _covers_surface(field):
            # The playfield's edges are off the surface: filling it paints every
            # pixel with the colour gfxdraw would, at the cost of a memset.
            probe = pygame.Surface((1, 1))
            gfxdraw.pixel(probe, 0, 0, self.bg_color)
            surf.fill(probe.get_at((0, 0)))
        else:
            surf.fill((0, 0, 0))  # the reused canvas must start black, as a new Surface does
            gfxdraw.aapolygon(surf, field.tolist(), self.bg_color)
            gfxdraw.filled_polygon(surf, field.tolist(), self.bg_color)

        car = np.array(self.car.hull.position, dtype=np.float64)
        near = np.flatnonzero(np.hypot(*(_GRASS_CENTRES - car).T) * zoom <= _SURFACE_REACH + 2 * _DRAW_MARGIN)
        grass = transform(_GRASS[near], angle, zoom, translation)
        for index in np.flatnonzero(_visible(grass)):
            poly = grass[index].tolist()
            gfxdraw.aapolygon(surf, poly, self.grass_color)
            gfxdraw.filled_polygon(surf, poly, self.grass_color)

        if not self.road_poly:
            return
        road = transform(self._road_arrays(), angle, zoom, translation)
        for index in np.flatnonzero(_visible(road)):
            poly = road[index].tolist()
            color = [int(c) for c in self.road_poly[index][1]]  # live: contacts recolour tiles
            gfxdraw.aapolygon(surf, poly, color)
            gfxdraw.filled_polygon(surf, poly, color)

    def _fast_render(self, mode: str):
        """``_render`` for the ``state_pixels`` and ``rgb_array`` modes."""
        pygame.font.init()
        if self.clock is None:
            self.clock = pygame.time.Clock()
        if "t" not in self.__dict__:
            return None  # reset() not called yet

        if self._canvas is None:
            self._canvas = pygame.Surface((WINDOW_W, WINDOW_H))
        self.surf = self._canvas  # reused: _fast_render_road paints every pixel first
        angle = -self.car.hull.angle
        zoom = 0.1 * SCALE * max(1 - self.t, 0) + ZOOM * SCALE * min(self.t, 1)
        scroll_x = -(self.car.hull.position[0]) * zoom
        scroll_y = -(self.car.hull.position[1]) * zoom
        trans = pygame.math.Vector2((scroll_x, scroll_y)).rotate_rad(angle)
        trans = (WINDOW_W / 2 + trans[0], WINDOW_H / 4 + trans[1])

        self._render_road(zoom, trans, angle)
        self.car.draw(self.surf, zoom, trans, angle, mode not in ["state_pixels_list", "state_pixels"])
        self.surf = pygame.transform.flip(self.surf, False, True)
        self._render_indicators(WINDOW_W, WINDOW_H)

        if self._font is None:
            self._font = pygame.font.Font(pygame.font.get_default_font(), 42)
        label = f"{self.reward:04.0f}"
        if self._text_cache is None or self._text_cache[0] != label:
            self._text_cache = (label, self._font.render(label, True, (255, 255, 255), (0, 0, 0)))
        text = self._text_cache[1]
        text_rect = text.get_rect()
        text_rect.center = (60, WINDOW_H - WINDOW_H * 2.5 / 40.0)
        self.surf.blit(text, text_rect)

        size = (STATE_W, STATE_H) if mode == "state_pixels" else (VIDEO_W, VIDEO_H)
        return self._create_image_array(self.surf, size)
