"""Compiled rasterisers that write the pixels pygame's gfxdraw writes.

CarRacing draws its playfield, grass and road with ``gfxdraw.aapolygon`` then
``gfxdraw.filled_polygon`` per polygon. Those are SDL_gfx's integer algorithms
(pygame-ce ships them in ``src_c/SDL_gfx``): coordinates truncated to Sint16,
Cohen-Sutherland clipping in float32, Wu anti-aliased edges with 8-bit weights
blended by ``_putPixelAlpha``'s unsigned 32-bit channel arithmetic, and a
scanline fill with 16.16 fixed-point crossings. This module is a from-scratch
implementation of the same arithmetic in numba, so one compiled call draws a
whole frame's ~700 polygons (most culled in a few instructions) instead of ~60
Python-level gfxdraw calls. It writes into the pygame surface's own pixel
buffer. ``tests/test_raster.py`` compares random polygons (on, off and across the
surface's edges, degenerate, huge) with gfxdraw pixel for pixel, and
``tests/test_fast_render.py`` whole episodes with gymnasium's renderer.

Only 32-bit surfaces without an alpha channel are handled (what
``pygame.Surface((w, h))`` gives); ``supports_surface`` says whether a surface
qualifies, and callers fall back to gymnasium's renderer otherwise.

Why by hand: no library exposes SDL_gfx's rasteriser on numpy buffers, and
gfxdraw's per-call cost (argument parsing, per-pixel function calls) is what
made rendering slow.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_U32 = 0xFFFFFFFF
_LEFT, _RIGHT, _BOTTOM, _TOP = 1, 2, 4, 8


def supports_surface(surface) -> bool:
    """True for a 32-bit surface, no alpha channel, byte channels at bits 0, 8 and 16, contiguous rows."""
    masks, shifts = surface.get_masks(), surface.get_shifts()
    return (
        surface.get_bytesize() == 4
        and masks[3] == 0
        and sorted(shifts[:3]) == [0, 8, 16]
        and all(mask == 0xFF << shift for mask, shift in zip(masks[:3], shifts[:3]))
        and surface.get_pitch() == 4 * surface.get_width()
    )


def channel_shifts(surface) -> np.ndarray:
    """(3,) int64: where ``surface``'s R, G and B bytes sit in a pixel."""
    return np.array(surface.get_shifts()[:3], dtype=np.int64)


@njit(cache=True, inline="always")
def _int16(value):
    """C's conversion of an int to Sint16 (two's-complement wrap)."""
    return ((value + 32768) & 0xFFFF) - 32768


@njit(cache=True, inline="always")
def _int32(value):
    return ((value + 2147483648) & _U32) - 2147483648


@njit(cache=True, inline="always")
def _spread(pixel):
    """A pixel's three low bytes (its channels), each in its own 16-bit lane."""
    return (pixel & 0xFF) | ((pixel & 0xFF00) << 8) | ((pixel & 0xFF0000) << 16)


@njit(cache=True, inline="always")
def _blend(pix, row, x, spread, alpha):
    """SDL_gfx ``_putPixelAlpha`` at an on-surface pixel (``pix[row, x]``) of an opaque colour that
    ``_spread`` has spread, all three channels in one int64.

    SDL_gfx blends each channel in unsigned 32-bit arithmetic:
    ``d + ((((c - d) mod 2^32) >> s) * alpha >> 8 << s)``, masked. For byte channels
    at shifts 0, 8 and 16 (``supports_surface``) the wraparound works out to the signed
    ``d + floor((c - d) * alpha / 256)`` (``tests/test_raster.py`` checks the two agree
    for every c, d and alpha), which is ``(c * alpha + d * (256 - alpha)) >> 8``: at most
    255 * 256, so each channel's sum stays in its 16-bit lane. The byte above the channels
    ends up 0, as SDL_gfx's ``R | G | B`` leaves it.
    """
    mixed = ((spread * alpha + _spread(np.int64(pix[row, x])) * (256 - alpha)) >> 8) & 0xFF00FF00FF
    pix[row, x] = (mixed & 0xFF) | ((mixed >> 8) & 0xFF00) | ((mixed >> 16) & 0xFF0000)


@njit(cache=True, inline="always")
def _put_pixel(pix, x, y, color, flip):
    """SDL_gfx ``_putPixelAlpha`` of an opaque colour at full alpha (a plain write) at (x, y); nothing off
    the surface. The weighted pixels of a line's steps are ``_blend``'s."""
    height, width = pix.shape
    if 0 <= x < width and 0 <= y < height:
        pix[height - 1 - y if flip else y, x] = color


@njit(cache=True, inline="always")
def _clamped(a, b, size):
    """SDL_gfx's h/vline clipping: (lo, hi) of the Sint16 run a..b (either order) within [0, size)."""
    a, b = _int16(a), _int16(b)
    return max(min(a, b), 0), min(max(a, b), size - 1)  # lo > hi: nothing to draw


@njit(cache=True)
def _hline(pix, x1, x2, y, color, flip):
    height, width = pix.shape
    y = _int16(y)
    lo, hi = _clamped(x1, x2, width)
    if 0 <= y < height and lo <= hi:
        pix[height - 1 - y if flip else y, lo : hi + 1] = color


@njit(cache=True)
def _vline(pix, x, y1, y2, color, flip):
    height, width = pix.shape
    x = _int16(x)
    lo, hi = _clamped(y1, y2, height)
    if flip:
        lo, hi = height - 1 - hi, height - 1 - lo
    if 0 <= x < width and lo <= hi:
        pix[lo : hi + 1, x] = color


@njit(cache=True, inline="always")
def _clip_code(x, y, right, bottom):
    code = 0
    if x < 0:
        code |= _LEFT
    elif x > right:
        code |= _RIGHT
    if y < 0:
        code |= _TOP
    elif y > bottom:
        code |= _BOTTOM
    return code


@njit(cache=True, inline="always")
def _float_to_int16(value):
    return _int16(np.int64(value))  # C's (Sint16) of a float: truncate toward zero


@njit(cache=True)
def _aaline(pix, x1, y1, x2, y2, color, flip):
    """SDL_gfx ``_aalineColor`` with ``draw_endpoint = 0`` (what aapolygon uses)."""
    height, width = pix.shape
    right, bottom = width - 1, height - 1
    # _clipLine: Cohen-Sutherland on Sint16 coordinates, slope in float32.
    while True:
        code1 = _clip_code(x1, y1, right, bottom)
        code2 = _clip_code(x2, y2, right, bottom)
        if (code1 | code2) == 0:
            break
        if code1 & code2:
            return
        if code1 == 0:
            x1, y1, x2, y2 = x2, y2, x1, y1
            code1 = code2
        if x2 != x1:
            slope = np.float32(y2 - y1) / np.float32(x2 - x1)
        else:
            slope = np.float32(1.0)
        if code1 & _LEFT:
            y1 = _int16(y1 + _float_to_int16(np.float32(0 - x1) * slope))
            x1 = 0
        elif code1 & _RIGHT:
            y1 = _int16(y1 + _float_to_int16(np.float32(right - x1) * slope))
            x1 = right
        elif code1 & _BOTTOM:
            if x2 != x1:
                x1 = _int16(x1 + _float_to_int16(np.float32(bottom - y1) / slope))
            y1 = bottom
        elif code1 & _TOP:
            if x2 != x1:
                x1 = _int16(x1 + _float_to_int16(np.float32(0 - y1) / slope))
            y1 = 0

    xx0, yy0, xx1, yy1 = x1, y1, x2, y2
    if yy0 > yy1:
        xx0, yy0, xx1, yy1 = xx1, yy1, xx0, yy0
    dx = xx1 - xx0
    dy = yy1 - yy0
    if dx == 0:
        if dy > 0:
            _vline(pix, x1, yy0, yy0 + dy, color, flip)
        else:
            _put_pixel(pix, x1, y1, color, flip)
        return
    if dy == 0:
        _hline(pix, xx0, xx0 + dx, y1, color, flip)
        return
    xdir = 1
    if dx < 0:
        xdir = -1
        dx = -dx
    _put_pixel(pix, x1, y1, color, flip)
    # Wu's steps, SDL_gfx's integer arithmetic. The clipped line lies on the surface, so a step's
    # first pixel needs no Sint16 wrap and no bounds check; its second one can fall one column (or
    # row) off the surface. The carry moves the line without a branch where it is unpredictable.
    height, width = pix.shape
    spread = _spread(np.int64(color))
    row, row_step = (height - 1 - yy0, -1) if flip else (yy0, 1)
    erracc = 0
    if dy > dx:
        erradj = (((dx << 16) // dy) << 16) & _U32
        for _ in range(dy - 1):
            before = erracc
            erracc = (erracc + erradj) & _U32
            xx0 += xdir * (erracc <= before)
            row += row_step
            weight = (erracc >> 24) & 255
            _blend(pix, row, xx0, spread, (255 * (255 - weight)) >> 8)
            if 0 <= xx0 + xdir < width:
                _blend(pix, row, xx0 + xdir, spread, (255 * weight) >> 8)
    else:
        erradj = (((dy << 16) // dx) << 16) & _U32
        on_surface = 0 <= row + row_step < height  # the row below the line's
        for _ in range(dx - 1):
            before = erracc
            erracc = (erracc + erradj) & _U32
            if erracc <= before:
                row += row_step
                on_surface = 0 <= row + row_step < height
            xx0 += xdir
            weight = (erracc >> 24) & 255
            _blend(pix, row, xx0, spread, (255 * (255 - weight)) >> 8)
            if on_surface:
                _blend(pix, row + row_step, xx0, spread, (255 * weight) >> 8)


@njit(cache=True)
def _aapolygon(pix, vx, vy, color, flip):
    """SDL_gfx ``aapolygonColor``: each edge, then the closing one, without endpoints."""
    n = vx.shape[0]
    for i in range(1, n):
        _aaline(pix, vx[i - 1], vy[i - 1], vx[i], vy[i], color, flip)
    _aaline(pix, vx[n - 1], vy[n - 1], vx[0], vy[0], color, flip)


@njit(cache=True, inline="always")
def _span_end(value):
    return (value >> 16) + ((value & 32768) >> 15)


@njit(cache=True)
def _fill_spans(vx, vy, height, spans, pairs, bounds):
    """The pixels SDL_gfx ``filledPolygonColorMT`` paints, row by row.

    For rows ``bounds[0] <= y <= bounds[1]`` (the polygon's rows on the surface),
    row ``y - bounds[0]`` of ``spans`` gets ``pairs`` (lo, hi) intervals: the fill
    paints x in [lo, hi] clipped to the surface. Crossings are SDL_gfx's
    ``(65536 * (y - y1) / (y2 - y1)) * (x2 - x1) + 65536 * x1`` for each edge
    with ``y1 <= y < y2`` (or ``y == maxy``), walked down each edge with an
    exact quotient-and-remainder step instead of one division per row.
    """
    n = vx.shape[0]
    miny, maxy = vy.min(), vy.max()
    row0, row1 = max(miny, 0), min(maxy, height - 1)
    bounds[0], bounds[1] = row0, row1
    if row1 < row0:
        return
    pairs[: row1 - row0 + 1] = 0  # crossings per row, until they become pairs below
    for i in range(n):
        ind1 = n - 1 if i == 0 else i - 1
        ya, yb = vy[ind1], vy[i]
        if ya < yb:
            xa, xb = vx[ind1], vx[i]
        elif ya > yb:
            ya, yb = yb, ya
            xa, xb = vx[i], vx[ind1]
        else:
            continue  # horizontal edges cross no scanline
        last = yb if yb == maxy else yb - 1  # rows [ya, yb), and yb itself on the last row
        first, last = max(ya, row0), min(last, row1)
        if first > last:
            continue
        dy, dx, base = yb - ya, xb - xa, _int32(65536 * xa)
        if 65536 * (last - ya) < 2147483648:  # no int32 overflow: step the quotient exactly
            numerator = 65536 * (first - ya)
            quotient, remainder = numerator // dy, numerator % dy
            quotient_step, remainder_step = 65536 // dy, 65536 % dy
            for y in range(first, last + 1):
                k = y - row0
                spans[k, pairs[k]] = _int32(_int32(quotient * dx) + base)
                pairs[k] += 1
                quotient += quotient_step
                remainder += remainder_step
                if remainder >= dy:
                    remainder -= dy
                    quotient += 1
        else:  # edges over 32768 rows tall: C's wrapped int arithmetic, row by row
            for y in range(first, last + 1):
                k = y - row0
                numerator = _int32(65536 * (y - ya))
                quotient = abs(numerator) // dy  # C division truncates toward zero
                if numerator < 0:
                    quotient = -quotient
                spans[k, pairs[k]] = _int32(_int32(quotient * dx) + base)
                pairs[k] += 1
    for k in range(row1 - row0 + 1):
        count = pairs[k]
        row = spans[k]
        for i in range(1, count):  # insertion sort: qsort's order for ints
            value = row[i]
            j = i - 1
            while j >= 0 and row[j] > value:
                row[j + 1] = row[j]
                j -= 1
            row[j + 1] = value
        for i in range(0, count - 1, 2):  # hlineColor(xa, xb): Sint16, swapped if reversed
            lo = _int16(_span_end(row[i] + 1))
            hi = _int16(_span_end(row[i + 1] - 1))
            row[i], row[i + 1] = min(lo, hi), max(lo, hi)
        pairs[k] = count // 2


@njit(cache=True)
def _paint_spans(pix, spans, pairs, bounds, color, flip):
    for y in range(bounds[0], bounds[1] + 1):
        k = y - bounds[0]
        for i in range(pairs[k]):
            _hline(pix, spans[k, 2 * i], spans[k, 2 * i + 1], y, color, flip)


@njit(cache=True)
def _covers_surface(pix, spans, pairs, bounds):
    """True if the fill paints every pixel of the surface."""
    height, width = pix.shape
    if bounds[0] != 0 or bounds[1] != height - 1:
        return False
    for k in range(height):
        covered = False
        for i in range(pairs[k]):
            if spans[k, 2 * i] <= 0 and spans[k, 2 * i + 1] >= width - 1:
                covered = True
        if not covered:
            return False
    return True


@njit(cache=True)
def _new_fill(height, n):
    return np.empty((height, n), np.int64), np.empty(height, np.int64), np.empty(2, np.int64)


@njit(cache=True)
def _truncate(points, vx, vy):
    """gfxdraw's coordinate conversion: int() of the float, then (Sint16)."""
    for i in range(points.shape[0]):
        vx[i] = _float_to_int16(points[i, 0])
        vy[i] = _float_to_int16(points[i, 1])


@njit(cache=True)
def _draw(pix, vx, vy, color, fill, flip):
    """``gfxdraw.aapolygon`` then ``gfxdraw.filled_polygon`` of integer vertices."""
    _fill_spans(vx, vy, pix.shape[0], fill[0], fill[1], fill[2])
    _aapolygon(pix, vx, vy, color, flip)
    _paint_spans(pix, fill[0], fill[1], fill[2], color, flip)


@njit(cache=True)
def draw_polygon(pix, points, color, flip=False):
    """``gfxdraw.aapolygon`` then ``gfxdraw.filled_polygon`` of float ``points`` ((n, 2)) in one colour
    (upside down with ``flip``, as ``draw_road``)."""
    n = points.shape[0]
    vx = np.empty(n, np.int64)
    vy = np.empty(n, np.int64)
    _truncate(points, vx, vy)
    _draw(pix, vx, vy, color, _new_fill(pix.shape[0], n), flip)


@njit(cache=True)
def draw_road(pix, polygons, colors, reach, flip=False):
    """Draw CarRacing's ``_render_road`` polygons into ``pix`` ((H, W) uint32).

    Args:
        polygons: (N, 4, 2) float64 screen coordinates; polygon 0 is the playfield,
            always drawn; the others are skipped, as gymnasium skips them, when no
            vertex lies within ``reach`` pixels of the surface (its MAX_SHAPE_DIM test).
        colors: (N,) int64 mapped pixel values.
        flip: draw upside down, row ``y`` into row ``H - 1 - y``: the frame
            ``pygame.transform.flip(surface, False, True)`` would make, without the copy.
    """
    height, width = pix.shape
    n = polygons.shape[1]
    vx = np.empty(n, np.int64)
    vy = np.empty(n, np.int64)
    fill = _new_fill(height, n)

    _truncate(polygons[0], vx, vy)
    _fill_spans(vx, vy, height, fill[0], fill[1], fill[2])
    if _covers_surface(pix, fill[0], fill[1], fill[2]):
        pix[:, :] = colors[0]  # the fill paints every pixel, over whatever the edges drew
    else:
        pix[:, :] = 0  # gymnasium draws on a new (black) surface
        _aapolygon(pix, vx, vy, colors[0], flip)
        _paint_spans(pix, fill[0], fill[1], fill[2], colors[0], flip)

    for p in range(1, polygons.shape[0]):
        near = False
        for i in range(n):
            x, y = polygons[p, i, 0], polygons[p, i, 1]
            if -reach <= x <= width + reach and -reach <= y <= height + reach:
                near = True
                break
        if not near:
            continue
        _truncate(polygons[p], vx, vy)
        _draw(pix, vx, vy, colors[p], fill, flip)


@njit(cache=True)
def transform_points(points, cos, sin, quarter, zoom, tx, ty, out):
    """``fast_render.transform`` of (n, 2) float64 ``points`` into ``out``, without numpy's temporaries.

    ``quarter`` is ``_rotation``'s exact 90-degree case (0-3), or -1 to rotate by
    ``cos`` and ``sin``; the arithmetic is the same float64 operations in the same order.
    """
    for i in range(points.shape[0]):
        x, y = points[i, 0], points[i, 1]
        if quarter < 0:
            rx, ry = cos * x - sin * y, sin * x + cos * y
        elif quarter == 0:
            rx, ry = x, y
        elif quarter == 1:
            rx, ry = -y, x
        elif quarter == 2:
            rx, ry = -x, -y
        else:
            rx, ry = y, -x
        out[i, 0] = rx * zoom + tx
        out[i, 1] = ry * zoom + ty


@njit(cache=True)
def car_world_points(local, ends, frame_of, frames, out):
    """Box2D's ``transform * v`` (``b2Mul``, float32) of each polygon's local vertices into ``out`` (float64).

    Polygon ``k`` owns ``local[ends[k-1]:ends[k]]`` and body frame ``frames[frame_of[k]]``
    = (cos, sin, x, y), all float32 as Box2D stores them.
    """
    start = 0
    for k in range(ends.shape[0]):
        c, s, px, py = frames[frame_of[k], 0], frames[frame_of[k], 1], frames[frame_of[k], 2], frames[frame_of[k], 3]
        for i in range(start, ends[k]):
            lx, ly = local[i, 0], local[i, 1]
            out[i, 0] = np.float64((c * lx - s * ly) + px)
            out[i, 1] = np.float64((s * lx + c * ly) + py)
        start = ends[k]


@njit(cache=True, inline="always")
def _row(height, y, flip):
    return height - 1 - y if flip else y


@njit(cache=True)
def _span(pix, x1, x2, y, color, flip):
    """pygame.draw's clipped horizontal line from x1 to x2 (either order) on row y."""
    height, width = pix.shape
    lo, hi = max(min(x1, x2), 0), min(max(x1, x2), width - 1)
    if 0 <= y < height and lo <= hi:
        pix[_row(height, y, flip), lo : hi + 1] = color


@njit(cache=True)
def _fillpoly(pix, vx, vy, color, flip, crossings):
    """pygame-ce's ``draw_fillpoly`` (``pygame.draw.polygon`` with width 0, four or more vertices).

    Its one surprising line: each row's crossing is a float32 quotient, floored when an
    even number of (vertex-order) edges crossed the row before it and ceiled otherwise.
    """
    n = vx.shape[0]
    miny, maxy = vy.min(), vy.max()
    if miny == maxy:
        _span(pix, vx.min(), vx.max(), miny, color, flip)
        return
    height = pix.shape[0]
    for y in range(max(miny, 0), min(maxy, height - 1) + 1):  # rows off the surface draw nothing
        count = 0
        for i in range(n):
            j = i - 1 if i else n - 1
            y1, y2, x1, x2 = vy[j], vy[i], vx[j], vx[i]
            if y1 > y2:
                y1, y2, x1, x2 = y2, y1, x2, x1
            elif y1 == y2:
                continue
            if (y1 <= y < y2) or (y == maxy and y2 == maxy):
                quotient = np.float32(_int32((y - y1) * (x2 - x1))) / np.float32(y2 - y1)
                crossing = math.floor(quotient) if count % 2 == 0 else math.ceil(quotient)
                k = count  # insertion sort: the crossings in increasing x
                while k > 0 and crossings[k - 1] > crossing + x1:
                    crossings[k] = crossings[k - 1]
                    k -= 1
                crossings[k] = crossing + x1
                count += 1
        for i in range(0, count - 1, 2):
            _span(pix, crossings[i], crossings[i + 1], y, color, flip)
    for i in range(n):  # horizontal edges strictly inside the polygon's rows
        j = i - 1 if i else n - 1
        if miny < vy[i] < maxy and vy[j] == vy[i]:
            _span(pix, vx[i], vx[j], vy[i], color, flip)


@njit(cache=True)
def fill_polygons(pix, points, ends, colors, flip=False):
    """``pygame.draw.polygon(surface, colour, points)`` for each polygon, in order.

    Polygon ``k`` is ``points[ends[k-1]:ends[k]]`` (float64 screen coordinates, at least
    four vertices: pygame draws triangles with another routine), in mapped colour
    ``colors[k]``; vertices are truncated toward zero, as pygame's conversion does.
    ``flip`` draws upside down, as ``draw_road``. ``tests/test_raster.py`` compares
    random polygons with pygame pixel for pixel.
    """
    start = 0
    crossings = np.empty(points.shape[0] + 1, np.int64)
    for k in range(ends.shape[0]):
        end = ends[k]
        vx = np.empty(end - start, np.int64)
        vy = np.empty(end - start, np.int64)
        for i in range(start, end):
            vx[i - start] = np.int64(points[i, 0])
            vy[i - start] = np.int64(points[i, 1])
        _fillpoly(pix, vx, vy, colors[k], flip, crossings)
        start = end
