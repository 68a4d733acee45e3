"""A faster CarRacing renderer that draws the same pixels as gymnasium's.

gymnasium's ``_render`` rotates ~730 polygons one vertex at a time in Python,
hands the visible ones to two gfxdraw calls each, builds a new 1000x800 surface,
a flipped copy of it and a font every frame. Here the track's polygons are
stacked once per track and transformed with numpy in one go, a compiled
rasteriser (``raster.py``: SDL_gfx's own integer algorithms) culls and draws all
of them in one call, upside down, straight into a surface that lives as long as
the env, so no frame is ever flipped; the font, the reward text and the
scaled-down surface are reused. The car's vertices are transformed in one numpy
pass and handed to the same ``pygame.draw.polygon`` calls, on a scratch canvas
holding a copy of the road around the car, whose box is then copied back
flipped. The indicators, the text and the final smoothscale are gymnasium's and
pygame's own calls, so frames are bit-identical (``tests/test_fast_render.py``
checks whole episodes).

Exactness traps (docs/design.md): pygame's ``rotate_rad`` reduces the angle with
``fmod(2 pi)`` and snaps angles within 1e-6 of a multiple of 90 degrees to exact
rotations — ``_rotation`` reproduces both; and the contact listener rewrites a
tile's colour in place when a wheel touches it, so the tiles' colour arrays are
re-pointed at rows of one stacked array that the renderer reads every frame.

No library draws CarRacing faster with identical output, hence this module.
"""

from __future__ import annotations

import math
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
# Pixels around the car's points that pygame.draw.polygon may touch (it truncates or
# rounds the float points, and outlines the filled shape): 2 is more than enough.
_CAR_BOX_MARGIN = 2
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


def _box(points: np.ndarray) -> tuple[slice, slice]:
    """(rows, columns) of the window that hold every pixel polygons through ``points`` ((n, 2)) can draw."""
    (x0, y0), (x1, y1) = np.floor(points.min(axis=0)).tolist(), np.ceil(points.max(axis=0)).tolist()
    m = _CAR_BOX_MARGIN
    rows = slice(max(0, int(y0) - m), max(0, min(WINDOW_H, int(y1) + m + 1)))
    cols = slice(max(0, int(x0) - m), max(0, min(WINDOW_W, int(x1) + m + 1)))
    return rows, cols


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
    _color_cache: dict | None = None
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

    def _car_polygons(self, zoom: float, translation, angle: float) -> tuple[list[tuple[list[int], list]], tuple]:
        """``Car.draw``'s polygons without particles (the ``state_pixels`` case), in its order:
        (colour, screen points) each, the vertices transformed in one go; and the
        (rows, columns) box of the window they can draw on.

        Box2D's ``transform * v`` is float32 arithmetic (``b2Mul``), reproduced here
        with float32 numpy; the rotation, zoom and translation are ``transform``'s.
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
        frames, shapes, colors = [], [], []
        for obj, fixtures in self._car_parts[1]:
            frame = obj.transform  # a body's fixtures share it; Car.draw reads it once per fixture
            rotation, position = frame.q, frame.position
            b2 = (rotation.c, rotation.s, position[0], position[1])
            color = [int(c * 255) for c in obj.color]
            stripe = _wheel_stripe(obj.phase) if "phase" in obj.__dict__ else None
            for vertices in fixtures:  # Car.draw: each fixture, then the wheel's white stripe, if seen
                frames.append(b2)
                shapes.append(vertices)
                colors.append(color)
                if stripe is not None:
                    frames.append(b2)
                    shapes.append(stripe)
                    colors.append(WHEEL_WHITE)
        frames = np.array(frames, dtype=np.float32)
        counts = [len(v) for v in shapes]
        local = np.concatenate(shapes)
        c, s, px, py = (np.repeat(frames[:, i], counts) for i in range(4))
        world = np.stack([(c * local[:, 0] - s * local[:, 1]) + px, (s * local[:, 0] + c * local[:, 1]) + py], axis=-1)
        screen = transform(world.astype(np.float64), angle, zoom, translation)
        points, ends = screen.tolist(), np.cumsum(counts).tolist()
        polygons = [(color, points[end - count : end]) for color, count, end in zip(colors, counts, ends)]
        return polygons, _box(screen)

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

        screen = transform(self._polygons, angle, zoom, trans)
        # The road is drawn upside down straight into the flipped surface, so the frame
        # is never flipped (gymnasium flips a copy of its surface every frame).
        flipped = _surface_view(self._flipped)
        raster.draw_road(flipped, screen, self._polygon_colors(), MAX_SHAPE_DIM, self._shifts, True)
        # pygame.draw cannot draw upside down, so the car goes onto the scratch canvas
        # over a copy of the road around it, and that box goes back flipped.
        road = flipped[::-1]
        if mode == "state_pixels":
            polygons, (rows, cols) = self._car_polygons(zoom, trans, angle)
            self._canvas_pixels[rows, cols] = road[rows, cols]
            for color, points in polygons:
                pygame.draw.polygon(self._canvas, color=color, points=points)
        else:  # rgb_array draws the skid particles too, anywhere on the window
            rows, cols = slice(None), slice(None)
            self._canvas_pixels[...] = road
            self.car.draw(self._canvas, zoom, trans, angle, True)
        road[rows, cols] = self._canvas_pixels[rows, cols]
        del flipped, road  # unlock: the text is blitted onto the flipped surface
        self.surf = self._flipped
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
        if size not in self._scaled:
            self._scaled[size] = pygame.Surface(size, 0, self._flipped)
        scaled = pygame.transform.smoothscale(self.surf, size, self._scaled[size])
        return np.transpose(np.array(pygame.surfarray.pixels3d(scaled)), axes=(1, 0, 2))
