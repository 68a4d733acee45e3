"""The compiled rasteriser writes exactly the pixels pygame's gfxdraw writes."""

import numpy as np
import pygame
import pytest
from numba import njit
from pygame import gfxdraw

from dagger_lightning.envs import raster

WIDTH, HEIGHT = 320, 240


def _noise_surface(rng):
    surface = pygame.Surface((WIDTH, HEIGHT))
    pixels = pygame.surfarray.pixels2d(surface)
    pixels[...] = rng.integers(0, 2**24, size=pixels.shape, dtype=np.uint32)
    del pixels
    return surface


def _random_quads(rng, count):
    """Quads of every kind the renderer meets: on and off the surface, crossing its
    edges and corners, tiny, huge, degenerate (repeated or collinear vertices),
    axis-aligned and diagonal edges, coordinates far past the surface."""
    quads = []
    for _ in range(count):
        kind = rng.integers(5)
        if kind == 0:  # anywhere near the surface
            quad = rng.uniform([-200, -200], [WIDTH + 200, HEIGHT + 200], size=(4, 2))
        elif kind == 1:  # small, around a random point
            quad = rng.uniform(-40, 400) + rng.uniform(-6, 6, size=(4, 2))
        elif kind == 2:  # huge, far-off vertices
            quad = rng.uniform(-20000, 20000, size=(4, 2))
        elif kind == 3:  # axis-aligned or 45-degree edges, integer vertices
            x, y = rng.integers(-50, WIDTH + 50), rng.integers(-50, HEIGHT + 50)
            w, h = rng.integers(0, 120, size=2)
            quad = np.array([(x, y), (x + w, y), (x + w, y + h), (x + (w if rng.random() < 0.5 else 0), y + w)])
        else:  # a rotated rectangle, as CarRacing's tiles are
            centre = rng.uniform([-100, -100], [WIDTH + 100, HEIGHT + 100])
            angle, half = rng.uniform(0, 2 * np.pi), rng.uniform(1, 150, size=2)
            corners = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)]) * half
            rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
            quad = centre + corners @ rotation.T
        quads.append(quad.astype(np.float64))
    return quads


@pytest.mark.parametrize("seed", range(4))
def test_polygons_match_gfxdraw(seed):
    rng = np.random.default_rng(seed)
    reference = _noise_surface(rng)
    ours = reference.copy()
    pixels = pygame.surfarray.pixels2d(ours).T
    for quad in _random_quads(rng, 300):
        color = tuple(int(c) for c in rng.integers(0, 256, size=3))
        points = quad.tolist()
        gfxdraw.aapolygon(reference, points, color)
        gfxdraw.filled_polygon(reference, points, color)
        raster.draw_polygon(pixels, quad, ours.map_rgb(color))
    expected = pygame.surfarray.pixels2d(reference).T
    differing = np.argwhere(pixels != expected)
    assert len(differing) == 0, f"{len(differing)} pixels differ, first at (y, x) = {differing[:3].tolist()}"


def test_flipped_drawing_is_the_flip_of_the_drawing():
    """``flip`` writes every pixel, blends included, where a top-to-bottom flip would put it."""
    rng = np.random.default_rng(11)
    upright = _noise_surface(rng)
    pixels = pygame.surfarray.pixels2d(upright).T
    flipped = np.ascontiguousarray(pixels[::-1])
    for quad in _random_quads(rng, 300):
        color = upright.map_rgb(tuple(int(c) for c in rng.integers(0, 256, size=3)))
        raster.draw_polygon(pixels, quad, color)
        raster.draw_polygon(flipped, quad, color, True)
    np.testing.assert_array_equal(flipped, pixels[::-1])


def test_blend_matches_sdl_gfx_unsigned_arithmetic():
    """The signed per-channel formula ``_blend`` documents equals SDL_gfx's uint32 one, for every value."""
    c, d = (a.ravel().astype(np.uint64) for a in np.meshgrid(np.arange(256), np.arange(256), indexing="ij"))
    u32 = np.uint64(0xFFFFFFFF)
    for shift in map(np.uint64, (0, 8, 16)):
        mask = np.uint64(0xFF) << shift
        cs, ds = c << shift, d << shift
        diff = (cs - ds) & u32  # wraps, as Uint32 subtraction does
        for alpha in map(np.uint64, range(256)):
            step = (((diff >> shift) * alpha) & u32) >> np.uint64(8)
            sdl = ((ds + ((step << shift) & u32)) & mask) >> shift
            signed = d.astype(np.int64) + (((c.astype(np.int64) - d.astype(np.int64)) * int(alpha)) >> 8)
            assert np.array_equal(sdl.astype(np.int64), signed), f"shift {shift}, alpha {alpha}"


@njit
def _blended_all(colors, dests):
    """``raster._blend`` of every colour over every destination pixel at every alpha."""
    out = np.empty((256, colors.shape[0], dests.shape[0]), np.uint32)
    pix = np.empty((1, 1), np.uint32)
    for alpha in range(256):
        for i in range(colors.shape[0]):
            spread = raster._spread(colors[i])
            for j in range(dests.shape[0]):
                pix[0, 0] = dests[j]
                raster._blend(pix, 0, 0, spread, alpha)
                out[alpha, i, j] = pix[0, 0]
    return out


def test_blend_computes_the_signed_formula_in_every_channel_at_once():
    """``_blend``'s one int64 holds all three channels: every channel value over every other, at every
    alpha, as the per-channel formula gives it, whatever the other channels hold, and the top byte 0."""
    rng = np.random.default_rng(5)
    values = np.arange(256, dtype=np.int64)
    # Channel k of colour i is values[(i + 97 k) % 256] and of destination j values[(j + 31 k) % 256],
    # so every (c, d) pair meets in every channel, beside varied neighbours; the top bytes are noise.
    colors = sum(values[(values + 97 * k) % 256] << (8 * k) for k in range(3))
    dests = sum(values[(values + 31 * k) % 256] << (8 * k) for k in range(3)) | (rng.integers(0, 256, 256) << 24)
    got = _blended_all(colors, dests.astype(np.uint32)).astype(np.int64)
    alpha = np.arange(256)[:, None, None]
    expected = np.zeros_like(got)
    for k in range(3):
        c = ((colors >> (8 * k)) & 255)[None, :, None]
        d = ((dests >> (8 * k)) & 255)[None, None, :]
        expected |= (d + (((c - d) * alpha) >> 8)) << (8 * k)
    np.testing.assert_array_equal(got, expected)


def test_unsupported_surfaces_are_refused():
    assert raster.supports_surface(pygame.Surface((8, 8)))
    assert not raster.supports_surface(pygame.Surface((8, 8), pygame.SRCALPHA))
    assert not raster.supports_surface(pygame.Surface((8, 8), 0, 24))


def _random_polygon(rng):
    """Four to eight vertices: anywhere around the surface, small (car-sized), or on integer pixels."""
    n = int(rng.choice([4, 5, 6, 8]))
    kind = rng.integers(3)
    if kind == 0:
        return rng.uniform([-40, -40], [WIDTH + 40, HEIGHT + 40], size=(n, 2))
    if kind == 1:
        return rng.uniform([0, 0], [WIDTH, HEIGHT]) + rng.uniform(-6, 6, size=(n, 2))
    return rng.integers([-10, -10], [WIDTH + 10, HEIGHT + 10], size=(n, 2)).astype(np.float64)


@pytest.mark.parametrize("flip", [False, True])
def test_filled_polygons_match_pygame_draw(flip):
    """``fill_polygons`` writes pygame.draw.polygon's pixels (its float32 parity-rounded crossings,
    horizontal edges, one-row polygons, clipping), upside down with ``flip``, polygons in order."""
    rng = np.random.default_rng(7 + flip)
    for _ in range(60):
        polygons = [_random_polygon(rng) for _ in range(int(rng.integers(1, 12)))]
        if rng.random() < 0.2:  # a polygon one pixel high
            polygons.append(np.array([(5.5, 30.2), (80.9, 30.7), (40.0, 30.1), (10.0, 30.9)]))
        colors = [tuple(int(c) for c in rng.integers(0, 256, size=3)) for _ in polygons]
        reference = _noise_surface(rng)
        start = pygame.surfarray.array2d(reference).T  # (H, W) copy of the noise
        for color, points in zip(colors, polygons):
            pygame.draw.polygon(reference, color, points.tolist())
        mapped = np.array([reference.map_rgb(color) for color in colors], dtype=np.int64)
        points, ends = np.concatenate(polygons), np.cumsum([len(p) for p in polygons])
        # flip: drawn upside down into the upside-down start, it must come out upright once flipped back
        canvas = start[::-1].copy() if flip else start
        raster.fill_polygons(canvas, points, ends, mapped, flip)
        np.testing.assert_array_equal(canvas[::-1] if flip else canvas, pygame.surfarray.array2d(reference).T)
