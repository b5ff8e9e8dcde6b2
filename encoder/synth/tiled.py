"""Real-size test BTFs: a DFMF file's texels repeated to any resolution.

A UBO2014 capture is 400 x 400 texels x 151 x 151 directions; measuring that
many texels synthetically would take days, but the tools' cost depends on the
size, not on the content.  :func:`tile_dfmf` takes a (small, e.g. synthetic
32 x 32) DFMF file and writes a DFMF of ``width`` x ``height`` texels whose
texel ``(x, y)`` is the source texel ``(x mod w, y mod h)``: the same ``U``
(the light-view factor does not depend on the texel) and the source's ``SxV``
rows repeated.  The result is therefore the exact periodic extension of the
source's factorisation (a texture tiled like any texture, cropped where the
size is not a multiple of the tile), written in seconds and with the factors'
bytes, not the decompressed BTF's.

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba.formats import open_btf, write_btf
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 3, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((4, 2, 3, 3), 0.25 + 0.1 * i), d, d, 3, 2)
>>> tmp = tempfile.mkdtemp()
>>> write_btf(b, os.path.join(tmp, "t.btf"), components=2, progress=False)
>>> tile_dfmf(os.path.join(tmp, "t.btf"), os.path.join(tmp, "big.btf"), 7, 5)
>>> big = open_btf(os.path.join(tmp, "big.btf"))
>>> big.width, big.height, abs(float(big.view(2).array[0]) - 0.45) < 1e-3
(7, 5, True)
"""

from __future__ import annotations

import struct

from pwt_mitsuba.atomic import atomic_output
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats.dfmf_writer import dfmf_header_bytes
from pwt_mitsuba.formats.ubo2014 import UBO2014BTF

__all__ = ["tile_dfmf"]


class _Resized:
    """What the DFMF header writer reads of a BTF, at another resolution."""

    def __init__(self, src, width, height):
        self.meta = dict(src.meta)
        self.cosine_included = src.cosine_included
        self.view_dirs, self.light_dirs = src.view_dirs, src.light_dirs
        self.n_views, self.n_lights = src.n_views, src.n_lights
        self.width, self.height = width, height


def tile_dfmf(src, out, width: int, height: int) -> None:
    """Write ``out``: the DFMF ``src`` with its texels repeated to ``width`` x ``height``.

    Every channel keeps its ``S`` and ``U`` bytes; ``SxV`` row ``y * width + x``
    is the source's row ``(y % h) * w + x % w``.  The colour model, scalar
    sizes and component counts are the source's.
    """
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise BTFError(out, f"tiled size {width} x {height} is empty")
    btf = UBO2014BTF(src)
    try:
        if btf.variant != "DFMF":
            raise BTFError(src, "tile_dfmf takes a DFMF file (this is FMF)")
        w, h = btf.width, btf.height
        rows = btf.n_views * btf.n_lights
        fh = btf._fh
        with atomic_output(out, inputs=[src]) as tmp, open(tmp, "wb") as f:
            f.write(dfmf_header_bytes(_Resized(btf, width, height), btf.color_model,
                                  btf.components))
            for fac in btf._factors:
                k, ss = fac["k"], fac["ss"]
                fh.seek(fac["u"] - k * ss)                  # S, then U: unchanged
                s_and_u = fh.read((k + rows * k) * ss)
                fh.seek(fac["sxv"])
                sxv = fh.read(w * h * k * ss)
                if len(s_and_u) != (k + rows * k) * ss or len(sxv) != w * h * k * ss:
                    raise BTFError(src, "file is truncated")
                f.write(struct.pack("<BIII", ss, k, rows, width * height))
                f.write(s_and_u)
                row = w * k * ss                            # one source texel row
                reps, rest = divmod(width, w)
                for y in range(height):
                    r = sxv[(y % h) * row:(y % h + 1) * row]
                    f.write(r * reps + r[:rest * k * ss])
    finally:
        btf.close()
