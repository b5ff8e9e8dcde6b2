"""Contact sheets: every (view, light) image of a BTF on one tone-mapped PNG.

Row ``i`` of the sheet is view ``i``, column ``j`` is light ``j``; each cell
is the rectified texel image, box-downsampled by an integer factor so the
sheet stays under ``max_side`` pixels, with a one-pixel dark gutter.  Cells
show texel row 0 at the top.  Tone mapping: one exposure for the whole sheet
(``key / mean``), then ``1 - exp(-x)`` and sRGB encoding, so relative
brightness between views and lights stays visible.

:class:`ContactSheet` collects views one at a time (a generator or writer
passes each view through :meth:`ContactSheet.add` while it streams), and
:func:`write_contact_sheet` draws a whole BTF.

Example
-------
>>> import tempfile, os
>>> from encoder.synth import generate
>>> b = generate("flat", size=4, directions="fast13", spp=1, depth=1, progress=False)
>>> p = os.path.join(tempfile.mkdtemp(), "sheet.png")
>>> sheet = write_contact_sheet(b, p)
>>> (sheet.rows, sheet.cols), os.path.getsize(p) > 0
((66, 66), True)
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output, check_output_path
from pwt_mitsuba.errors import BTFError

from .heightfield import _item

__all__ = ["ContactSheet", "write_contact_sheet"]


class ContactSheet:
    """An image of ``n_views x n_lights`` cells built view by view.

    Parameters
    ----------
    n_views, n_lights, height, width : int
        The BTF's sizes.
    max_side : int
        Largest sheet side in pixels (cells shrink by an integer factor).
    key : float
        Display value of the sheet's mean (before ``1 - exp(-x)``).
    """

    def __init__(self, n_views: int, n_lights: int, height: int, width: int, *,
                 max_side: int = 2048, key: float = 0.35):
        self.n_views, self.n_lights = int(n_views), int(n_lights)
        self.height, self.width = int(height), int(width)
        self.key = float(key)
        n = max(self.n_views, self.n_lights)
        target = max(2, max_side // n - 1)
        self.factor = max(1, math.ceil(max(self.height, self.width) / target))
        self.cell_h = max(1, self.height // self.factor)
        self.cell_w = max(1, self.width // self.factor)
        self.rows = self.n_views * (self.cell_h + 1) + 1
        self.cols = self.n_lights * (self.cell_w + 1) + 1
        self.pixels = dr.zeros(C.Float, self.rows * self.cols * 3)
        self.filled = [False] * self.n_views

    def add(self, i: int, view):
        """Place view ``i`` (tensor ``[n_lights, height, width, 3]``); returns ``view``."""
        expect = (self.n_lights, self.height, self.width, 3)
        if tuple(view.shape) != expect:
            raise BTFError(None, f"contact sheet: view {i} has shape {tuple(view.shape)}, "
                                 f"expected {expect}")
        f, ch, cw = self.factor, self.cell_h, self.cell_w
        n = self.n_lights * ch * cw * 3
        k = dr.arange(C.UInt32, n)
        c = k % 3
        x = (k // 3) % cw
        y = (k // (3 * cw)) % ch
        light = k // (3 * cw * ch)
        acc = dr.zeros(C.Float, n)
        for dy in range(f):
            for dx in range(f):
                src = ((light * self.height + y * f + dy) * self.width + x * f + dx) * 3 + c
                acc += dr.gather(C.Float, view.array, src)
        acc *= 1.0 / (f * f)
        row = i * (ch + 1) + 1 + y
        col = light * (cw + 1) + 1 + x
        dr.scatter(self.pixels, acc, (row * self.cols + col) * 3 + c)
        dr.eval(self.pixels)
        self.filled[i] = True
        return view

    def image(self):
        """The tone-mapped sheet: tensor ``[rows, cols, 3]`` in [0, 1], linear (sRGB on write)."""
        total = _item(dr.sum(self.pixels))
        cells = sum(self.filled) * self.n_lights * self.cell_h * self.cell_w * 3
        mean = total / cells if cells else 0.0
        scale = self.key / mean if mean > 0 else 1.0
        img = 1.0 - dr.exp(-dr.maximum(self.pixels, 0.0) * scale)
        return C.TensorXf(img, shape=(self.rows, self.cols, 3))

    def write(self, path, inputs=()):
        """Write the sheet as an 8-bit sRGB PNG (atomically)."""
        import mitsuba as mi
        arr = C.to_numpy(self.image())  # image bytes: the PNG encoder needs a host buffer
        bmp = mi.Bitmap(arr, mi.Bitmap.PixelFormat.RGB)
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, True)
        with atomic_output(path, inputs=inputs) as tmp:
            bmp.write(tmp, mi.Bitmap.FileFormat.PNG)


def write_contact_sheet(btf, path, *, max_side: int = 2048, key: float = 0.35) -> ContactSheet:
    """Draw every view of ``btf`` into a PNG at ``path``; returns the sheet."""
    inputs = (btf.path,) if btf.path else ()
    check_output_path(path, inputs)           # refused before every view is read, not after
    sheet = ContactSheet(btf.n_views, btf.n_lights, btf.height, btf.width,
                         max_side=max_side, key=key)
    for i, v in btf.views():
        sheet.add(i, v)
    sheet.write(path, inputs=inputs)
    return sheet
