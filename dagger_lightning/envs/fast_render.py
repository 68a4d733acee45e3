"""A faster CarRacing renderer that draws the same pixels as gymnasium's.

gymnasium's ``_render`` rotates ~730 polygons one vertex at a time in Python,
hands the visible ones to two gfxdraw calls each, builds a new 1000x800 surface,
a flipped copy of it and a font every frame. Here the track's polygons are
stacked once per track and transformed in one compiled pass, a compiled
rasteriser (``raster.py``: SDL_gfx's own integer algorithms) culls and draws all
of them in one call, upside down, straight into a surface that lives as long as
the env, so no frame is ever flipped; the font, the reward text and the
scaled-down surface are reused. The car's vertices and the indicators' bars are
computed as ``Car.draw`` and ``_render_indicators`` compute them, and filled by
``raster.fill_polygons`` (``pygame.draw.polygon``'s own fill rule) in one call
each, the car upside down too. The text and the final smoothscale are pygame's
own calls, so frames are bit-identical (``tests/test_fast_render.py`` checks
whole episodes).

Exactness traps (docs/design.md): pygame's ``rotate_rad`` reduces the angle with
``fmod(2 pi)`` and snaps angles within 1e-6 of a multiple of 90 degrees to exact
rotations — ``_rotation`` reproduces both; and the contact listener rewrites a
tile's colour in place when a wheel touches it, so the tiles' colour arrays are
re-pointed at rows of one stacked array that the renderer reads every frame.

No library draws CarRacing faster with identical output, hence this module.
"""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np
import pygame
from gymnasium.envs.box2d.car_dynamics import SIZE, WHEEL_R, WHEEL_W, WHEEL_WHITE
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

from dagger_lightning.envs import raster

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


def _transform_into(points: np.ndarray, angle: float, zoom: float, translation, out: np.ndarray) -> None:
    """Rotate (n, 2) ``points`` by ``angle``, scale by ``zoom`` and translate into ``out``, exactly as
    gymnasium does per vertex (``Vector2.rotate_rad``, then ``c * zoom + translation``)."""
    cos, sin, quarter = _rotation(angle)
    quarter = -1 if quarter is None else quarter
    raster.transform_points(points, cos, sin, quarter, zoom, translation[0], translation[1], out)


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


_FIELD = np.array(
    [[(PLAYFIELD, PLAYFIELD), (PLAYFIELD, -PLAYFIELD), (-PLAYFIELD, -PLAYFIELD), (-PLAYFIELD, PLAYFIELD)]],
    dtype=np.float64,
)
_BACKGROUND_AND_GRASS = np.concatenate([_FIELD, _grass_polygons()])


def _wheel_stripe(phase: float) -> np.ndarray | None:
    """The white stripe ``Car.draw`` paints on a wheel at ``phase`` (float32, as b2Vec2 stores it), or None."""
    a1 = phase
    a2 = phase + 1.2  # radians, as Car.draw
    s1, s2, c1, c2 = math.sin(a1), math.sin(a2), math.cos(a1), math.cos(a2)
    if s1 > 0 and s2 > 0:
        return None
    if s1 > 0:
        c1 = np.sign(c1)
    if s2 > 0:
        c2 = np.sign(c2)
    white = [
        (-WHEEL_W * SIZE, +WHEEL_R * c1 * SIZE),
        (+WHEEL_W * SIZE, +WHEEL_R * c1 * SIZE),
        (+WHEEL_W * SIZE, +WHEEL_R * c2 * SIZE),
        (-WHEEL_W * SIZE, +WHEEL_R * c2 * SIZE),
    ]
    return np.array(white, dtype=np.float32)


def _surface_view(surface: pygame.Surface) -> np.ndarray:
    """(H, W) uint32 view of a surface's pixels; the surface stays locked while it lives."""
    return pygame.surfarray.pixels2d(surface).T


class FastRenderMixin:
    """The fast, identical counterpart of CarRacing's ``_render`` for ``state_pixels`` and ``rgb_array``."""

    _linked_road_poly: list | None = None
    _polygons: np.ndarray | None = None  # (1 + 400 + P, 4, 2) world coordinates
    _road_colors: np.ndarray | None = None  # (P, 3) live tile colours
    _canvas: pygame.Surface | None = None
    _canvas_pixels: np.ndarray | None = None
    _flipped: pygame.Surface | None = None
    _scaled: dict | None = None
    _shifts: np.ndarray | None = None  # None: the surface is not one raster draws on
    _rgb_bytes: np.ndarray | None = None
    _color_cache: dict | None = None
    _screen: np.ndarray | None = None  # the polygons' screen coordinates, rewritten every frame
    _car_parts: tuple | None = None  # (car, [(body, [float32 vertices per fixture]) per drawn body])
    _font = None
    _text_cache: tuple[str, pygame.Surface] | None = None

    def _link_track(self) -> None:
        """Stack this track's polygons, and point every tile's colour at a row of one array."""
        self._road_colors = np.array([color for _, color in self.road_poly], dtype=np.float64).reshape(-1, 3)
        rows = {}
        for index, (poly, color) in enumerate(self.road_poly):
            if isinstance(color, np.ndarray):  # a tile; kerbs are constant tuples
                rows[id(color)] = self._road_colors[index]
                self.road_poly[index] = (poly, rows[id(color)])
        for tile in self.road or ():
            tile.color = rows.get(id(tile.color), tile.color)
        road = np.array([poly for poly, _ in self.road_poly], dtype=np.float64).reshape(-1, 4, 2)
        self._polygons = np.concatenate([_BACKGROUND_AND_GRASS, road])
        self._screen = np.empty_like(self._polygons)
        self._linked_road_poly = self.road_poly  # held, so a new track's list is never mistaken for it

    def _mapped(self, color) -> int:
        """The pixel value gfxdraw writes for ``color`` (pygame converts it, as gymnasium's call would)."""
        key = tuple(np.asarray(color).tolist())
        if key not in self._color_cache:
            probe = pygame.Surface((1, 1), 0, self._canvas)
            gfxdraw.pixel(probe, 0, 0, color)
            self._color_cache[key] = probe.get_at_mapped((0, 0))
        return self._color_cache[key]

    def _polygon_colors(self) -> np.ndarray:
        """(N,) mapped colours: playfield, 400 grass patches, then the road as gymnasium's ``int(c)`` sees it."""
        shifts = self._shifts
        rgb = self._road_colors.astype(np.int64)  # int() truncates, as gymnasium's [int(c) for c in color]
        road = (rgb[:, 0] << shifts[0]) | (rgb[:, 1] << shifts[1]) | (rgb[:, 2] << shifts[2])
        head = np.full(len(_BACKGROUND_AND_GRASS), self._mapped(self.grass_color), dtype=np.int64)
        head[0] = self._mapped(self.bg_color)
        return np.concatenate([head, road])

    def _car_polygons(self, zoom: float, translation, angle: float) -> tuple[list, np.ndarray, np.ndarray]:
        """``Car.draw``'s polygons without particles (the ``state_pixels`` case), in its order:
        the RGB colour of each, their (n, 2) float64 screen points, and each polygon's end in them.

        Box2D's ``transform * v`` is float32 arithmetic (``b2Mul``), reproduced in float32
        (``raster.car_world_points``); the rotation, zoom and translation are ``_transform_into``'s.
        The points are the same floats ``Car.draw`` hands ``pygame.draw.polygon``
        (``tests/test_fast_render.py`` compares every call).
        """
        car = self.car
        if self._car_parts is None or self._car_parts[0] is not car:
            parts = [
                (body, [np.array(fixture.shape.vertices, dtype=np.float32) for fixture in body.fixtures])
                for body in car.drawlist
            ]
            self._car_parts = (car, parts)
        frames, shapes, frame_of, colors = [], [], [], []
        for index, (obj, fixtures) in enumerate(self._car_parts[1]):
            frame = obj.transform  # a body's fixtures share it; Car.draw reads it once per fixture
            rotation, position = frame.q, frame.position
            frames.append((rotation.c, rotation.s, position[0], position[1]))
            color = [int(c * 255) for c in obj.color]
            stripe = _wheel_stripe(obj.phase) if "phase" in obj.__dict__ else None
            for vertices in fixtures:  # Car.draw: each fixture, then the wheel's white stripe, if seen
                shapes.append(vertices)
                frame_of.append(index)
                colors.append(color)
                if stripe is not None:
                    shapes.append(stripe)
                    frame_of.append(index)
                    colors.append(WHEEL_WHITE)
        local = np.concatenate(shapes)
        ends = np.cumsum([len(v) for v in shapes])
        world = np.empty((len(local), 2))
        raster.car_world_points(local, ends, np.array(frame_of), np.array(frames, dtype=np.float32), world)
        screen = np.empty_like(world)
        _transform_into(world, angle, zoom, translation, screen)
        return colors, screen, ends

    def _indicator_polygons(self) -> tuple[list, np.ndarray, np.ndarray]:
        """``_render_indicators``' polygons (colour, points, ends as ``_car_polygons``), the same floats."""
        W, H = WINDOW_W, WINDOW_H  # gymnasium passes these to _render_indicators(W, H)
        s, h = W / 40.0, H / 40.0
        car = self.car
        true_speed = np.sqrt(np.square(car.hull.linearVelocity[0]) + np.square(car.hull.linearVelocity[1]))
        wheels = car.wheels
        shown = [
            (true_speed, "vertical", 5, 0.02 * true_speed, (255, 255, 255)),
            (wheels[0].omega, "vertical", 7, 0.01 * wheels[0].omega, (0, 0, 255)),
            (wheels[1].omega, "vertical", 8, 0.01 * wheels[1].omega, (0, 0, 255)),
            (wheels[2].omega, "vertical", 9, 0.01 * wheels[2].omega, (51, 0, 255)),
            (wheels[3].omega, "vertical", 10, 0.01 * wheels[3].omega, (51, 0, 255)),
            (wheels[0].joint.angle, "horizontal", 20, -10.0 * wheels[0].joint.angle, (0, 255, 0)),
            (car.hull.angularVelocity, "horizontal", 30, -0.8 * car.hull.angularVelocity, (255, 0, 0)),
        ]
        colors, points = [(0, 0, 0)], [(W, H), (W, H - 5 * h), (0, H - 5 * h), (0, H)]
        for value, kind, place, val, color in shown:
            if abs(value) > 1e-4:  # render_if_min
                colors.append(color)
                if kind == "vertical":
                    top = H - (h + h * val)
                    points += [(place * s, top), ((place + 1) * s, top)]
                    points += [((place + 1) * s, H - h), ((place + 0) * s, H - h)]
                else:
                    points += [
                        ((place + 0) * s, H - 4 * h),
                        ((place + val) * s, H - 4 * h),
                        ((place + val) * s, H - 2 * h),
                        ((place + 0) * s, H - 2 * h),
                    ]
        return colors, np.array(points, dtype=np.float64), np.arange(4, 4 * len(colors) + 1, 4)

    def _draw_polygons(self, pixels: np.ndarray, polygons: tuple, flip: bool) -> None:
        """``pygame.draw.polygon`` of each of ``polygons`` (as ``_car_polygons`` gives them) into ``pixels``."""
        colors, points, ends = polygons
        mapped = np.array([self._mapped(color) for color in colors], dtype=np.int64)
        raster.fill_polygons(pixels, points, ends, mapped, flip)

    def _setup_surfaces(self) -> None:
        self._canvas = pygame.Surface((WINDOW_W, WINDOW_H))  # gymnasium's call: the same pixel format
        if not raster.supports_surface(self._canvas):
            warnings.warn(
                f"The fast renderer draws on 32-bit surfaces without alpha; this display gives "
                f"{self._canvas.get_bitsize()}-bit ones with masks {self._canvas.get_masks()}, "
                "so gymnasium's renderer is used.",
                stacklevel=3,
            )
            return
        self._canvas_pixels = _surface_view(self._canvas)  # the car is drawn here; never blitted
        self._flipped = pygame.Surface((WINDOW_W, WINDOW_H), 0, self._canvas)
        self._scaled = {}
        self._shifts = raster.channel_shifts(self._canvas)
        # Where each channel's byte sits in a pixel's four, on this machine's byte order.
        self._rgb_bytes = self._shifts // 8 if sys.byteorder == "little" else 3 - self._shifts // 8
        self._color_cache = {}

    def _fast_render(self, mode: str):
        """``_render`` for the ``state_pixels`` and ``rgb_array`` modes."""
        if self._canvas is None:
            self._setup_surfaces()
        if self._shifts is None:
            return super()._render(mode)
        pygame.font.init()
        if self.clock is None:
            self.clock = pygame.time.Clock()
        if "t" not in self.__dict__:
            return None  # reset() not called yet
        if self.road_poly is not self._linked_road_poly:
            self._link_track()

        angle = -self.car.hull.angle
        zoom = 0.1 * SCALE * max(1 - self.t, 0) + ZOOM * SCALE * min(self.t, 1)
        scroll_x = -(self.car.hull.position[0]) * zoom
        scroll_y = -(self.car.hull.position[1]) * zoom
        trans = pygame.math.Vector2((scroll_x, scroll_y)).rotate_rad(angle)
        trans = (WINDOW_W / 2 + trans[0], WINDOW_H / 4 + trans[1])

        screen = self._screen
        _transform_into(self._polygons.reshape(-1, 2), angle, zoom, trans, screen.reshape(-1, 2))
        # The road and the car are drawn upside down straight into the flipped surface, so
        # the frame is never flipped (gymnasium flips a copy of its surface every frame).
        flipped = _surface_view(self._flipped)
        raster.draw_road(flipped, screen, self._polygon_colors(), MAX_SHAPE_DIM, True)
        if mode == "state_pixels":
            self._draw_polygons(flipped, self._car_polygons(zoom, trans, angle), flip=True)
        else:  # rgb_array draws the skid particles too, with pygame, on the scratch canvas
            road = flipped[::-1]
            self._canvas_pixels[...] = road
            self.car.draw(self._canvas, zoom, trans, angle, True)
            road[...] = self._canvas_pixels
            del road
        self._draw_polygons(flipped, self._indicator_polygons(), flip=False)  # drawn on the flipped frame
        del flipped  # unlock: the text is blitted onto the flipped surface
        self.surf = self._flipped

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
        if size not in self._scaled:
            self._scaled[size] = pygame.Surface(size, 0, self._flipped)
        scaled = pygame.transform.smoothscale(self.surf, size, self._scaled[size])
        pixels = _surface_view(scaled).view(np.uint8).reshape(size[1], size[0], 4)
        return pixels[..., self._rgb_bytes]  # (H, W, RGB), copied
