"""Figures without a plotting library: a canvas with images, text, lines and markers.

The project writes its pictures (side-by-side comparisons, rate-distortion
curves) with Dr.Jit and Mitsuba's PNG writer only.  A :class:`Canvas` is an
RGB image on the compute backend; everything is drawn with vectorised
gathers/scatters (text through a built-in 5 x 7 pixel font).

Example
-------
>>> c = Canvas(40, 20, background=(1, 1, 1))
>>> c.text(2, 2, "PWT 1.5", scale=1, color=(0, 0, 0))
>>> c.line(0, 19, 39, 0, color=(1, 0, 0))
>>> c.width, c.height
(40, 20)
"""

from __future__ import annotations

import os

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output

__all__ = ["Canvas", "text_width", "GLYPH_W", "GLYPH_H"]

GLYPH_W, GLYPH_H = 5, 7

# 5 x 7 font: each glyph is 7 rows of 5 bits (MSB = left column)
_FONT = {
    " ": "00000 00000 00000 00000 00000 00000 00000",
    "A": "01110 10001 10001 11111 10001 10001 10001", "B": "11110 10001 10001 11110 10001 10001 11110",
    "C": "01110 10001 10000 10000 10000 10001 01110", "D": "11110 10001 10001 10001 10001 10001 11110",
    "E": "11111 10000 10000 11110 10000 10000 11111", "F": "11111 10000 10000 11110 10000 10000 10000",
    "G": "01110 10001 10000 10111 10001 10001 01111", "H": "10001 10001 10001 11111 10001 10001 10001",
    "I": "01110 00100 00100 00100 00100 00100 01110", "J": "00111 00010 00010 00010 00010 10010 01100",
    "K": "10001 10010 10100 11000 10100 10010 10001", "L": "10000 10000 10000 10000 10000 10000 11111",
    "M": "10001 11011 10101 10101 10001 10001 10001", "N": "10001 10001 11001 10101 10011 10001 10001",
    "O": "01110 10001 10001 10001 10001 10001 01110", "P": "11110 10001 10001 11110 10000 10000 10000",
    "Q": "01110 10001 10001 10001 10101 10010 01101", "R": "11110 10001 10001 11110 10100 10010 10001",
    "S": "01111 10000 10000 01110 00001 00001 11110", "T": "11111 00100 00100 00100 00100 00100 00100",
    "U": "10001 10001 10001 10001 10001 10001 01110", "V": "10001 10001 10001 10001 10001 01010 00100",
    "W": "10001 10001 10001 10101 10101 10101 01010", "X": "10001 10001 01010 00100 01010 10001 10001",
    "Y": "10001 10001 01010 00100 00100 00100 00100", "Z": "11111 00001 00010 00100 01000 10000 11111",
    "0": "01110 10001 10011 10101 11001 10001 01110", "1": "00100 01100 00100 00100 00100 00100 01110",
    "2": "01110 10001 00001 00010 00100 01000 11111", "3": "11111 00010 00100 00010 00001 10001 01110",
    "4": "00010 00110 01010 10010 11111 00010 00010", "5": "11111 10000 11110 00001 00001 10001 01110",
    "6": "00110 01000 10000 11110 10001 10001 01110", "7": "11111 00001 00010 00100 01000 01000 01000",
    "8": "01110 10001 10001 01110 10001 10001 01110", "9": "01110 10001 10001 01111 00001 00010 01100",
    ".": "00000 00000 00000 00000 00000 01100 01100", ",": "00000 00000 00000 00000 01100 00100 01000",
    ":": "00000 01100 01100 00000 01100 01100 00000", "-": "00000 00000 00000 11111 00000 00000 00000",
    "+": "00000 00100 00100 11111 00100 00100 00000", "=": "00000 00000 11111 00000 11111 00000 00000",
    "%": "11000 11001 00010 00100 01000 10011 00011", "/": "00000 00001 00010 00100 01000 10000 00000",
    "(": "00010 00100 01000 01000 01000 00100 00010", ")": "01000 00100 00010 00010 00010 00100 01000",
    "|": "00100 00100 00100 00100 00100 00100 00100", "_": "00000 00000 00000 00000 00000 00000 11111",
    "x": "00000 00000 10001 01010 00100 01010 10001", "<": "00010 00100 01000 10000 01000 00100 00010",
    ">": "01000 00100 00010 00001 00010 00100 01000", "?": "01110 10001 00001 00010 00100 00000 00100",
}
_CHARS = "".join(_FONT)
_INDEX = {ch: i for i, ch in enumerate(_CHARS)}
_BITS = [int(b) for ch in _CHARS for row in _FONT[ch].split() for b in row]


def text_width(text: str, scale: int = 1) -> int:
    """Width in pixels of ``text`` (1 pixel between glyphs)."""
    return len(text) * (GLYPH_W + 1) * scale


class Canvas:
    """An RGB image [height, width, 3] on the compute backend, with drawing helpers."""

    def __init__(self, width: int, height: int, background=(1.0, 1.0, 1.0)):
        self.width, self.height = int(width), int(height)
        n = self.width * self.height
        i = dr.arange(C.UInt32, 3 * n) % 3
        self.data = dr.select(i == 0, background[0], dr.select(i == 1, background[1],
                                                                background[2]))
        self.data = C.Float(self.data)
        self._font = C.Float(_BITS)

    # -- pasting and filling ------------------------------------------------------
    def paste(self, img, x: int, y: int):
        """Copy image tensor ``img`` [h, w, 3] (values in [0, 1]) with top-left at (x, y)."""
        h, w = img.shape[0], img.shape[1]
        i = dr.arange(C.UInt32, h * w * 3)
        c = i % 3
        px = (i // 3) % w
        py = i // (3 * w)
        X, Y = C.Int32(px) + x, C.Int32(py) + y
        ok = (X >= 0) & (X < self.width) & (Y >= 0) & (Y < self.height)
        src = img.array if img.shape[2] == 3 else dr.gather(
            C.Float, img.array, (i // 3) * img.shape[2] + c)
        dst = (C.UInt32(Y) * self.width + C.UInt32(X)) * 3 + c
        dr.scatter(self.data, src, dst, active=ok)

    def fill(self, x: int, y: int, w: int, h: int, color):
        """Fill a rectangle."""
        if w <= 0 or h <= 0:
            return
        i = dr.arange(C.UInt32, w * h * 3)
        c = i % 3
        X = C.Int32((i // 3) % w) + x
        Y = C.Int32(i // (3 * w)) + y
        ok = (X >= 0) & (X < self.width) & (Y >= 0) & (Y < self.height)
        val = dr.select(c == 0, color[0], dr.select(c == 1, color[1], color[2]))
        dr.scatter(self.data, C.Float(val), (C.UInt32(Y) * self.width + C.UInt32(X)) * 3 + c,
                   active=ok)

    # -- text ---------------------------------------------------------------------
    def text(self, x: int, y: int, text: str, scale: int = 2, color=(0.0, 0.0, 0.0)):
        """Draw ``text`` (the font's characters; lower case is drawn upper case)."""
        text = "".join(ch if ch in _INDEX else ch.upper() if ch.upper() in _INDEX else "?"
                       for ch in text)
        if not text:
            return
        cw, ch_h = (GLYPH_W + 1) * scale, GLYPH_H * scale
        w, h = cw * len(text), ch_h
        i = dr.arange(C.UInt32, w * h)
        px, py = i % w, i // w
        k = px // cw
        gx = (px % cw) // scale
        gy = py // scale
        glyph = dr.gather(C.UInt32, C.UInt32([_INDEX[c] for c in text]), k)
        on = (gx < GLYPH_W) & (dr.gather(C.Float, self._font,
                                         glyph * (GLYPH_W * GLYPH_H) + gy * GLYPH_W
                                         + dr.minimum(gx, GLYPH_W - 1)) > 0.5)
        X, Y = C.Int32(px) + x, C.Int32(py) + y
        ok = on & (X >= 0) & (X < self.width) & (Y >= 0) & (Y < self.height)
        base = (C.UInt32(Y) * self.width + C.UInt32(X)) * 3
        for c in range(3):
            dr.scatter(self.data, C.Float(color[c]), base + c, active=ok)

    # -- vector drawing ----------------------------------------------------------
    def line(self, x0, y0, x1, y1, color=(0.0, 0.0, 0.0), width: int = 1):
        """Draw a line segment (sampled densely, ``width`` pixels thick)."""
        n = int(max(abs(x1 - x0), abs(y1 - y0)) * 2) + 2
        t = dr.arange(C.Float, n) / (n - 1)
        xs = x0 + (x1 - x0) * t
        ys = y0 + (y1 - y0) * t
        r = width // 2
        for dy in range(-r, width - r):
            for dx in range(-r, width - r):
                self._dots(xs + dx, ys + dy, color)

    def polyline(self, points, color=(0.0, 0.0, 0.0), width: int = 2):
        for (a, b), (c, d) in zip(points[:-1], points[1:]):
            self.line(a, b, c, d, color, width)

    def marker(self, x, y, color=(0.0, 0.0, 0.0), size: int = 3):
        self.fill(int(round(x)) - size, int(round(y)) - size, 2 * size + 1, 2 * size + 1, color)

    def _dots(self, xs, ys, color):
        X = C.Int32(dr.round(xs))
        Y = C.Int32(dr.round(ys))
        ok = (X >= 0) & (X < self.width) & (Y >= 0) & (Y < self.height)
        base = (C.UInt32(Y) * self.width + C.UInt32(X)) * 3
        for c in range(3):
            dr.scatter(self.data, C.Float(color[c]), base + c, active=ok)

    # -- output -------------------------------------------------------------------
    def tensor(self):
        return C.TensorXf(self.data, shape=(self.height, self.width, 3))

    def save_png(self, path, inputs=()):
        """Write the canvas (display values in [0, 1], no further tone mapping) as PNG."""
        import mitsuba as mi
        from pwt_mitsuba.variants import ensure_variant
        ensure_variant()
        bm = mi.Bitmap(C.to_numpy(self.tensor()), mi.Bitmap.PixelFormat.RGB)
        bm = bm.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=False)
        with atomic_output(os.fspath(path), inputs=inputs) as tmp:
            bm.write(tmp, mi.Bitmap.FileFormat.PNG)
