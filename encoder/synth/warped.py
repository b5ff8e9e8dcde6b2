"""Real-size test BTFs that do not repeat: a DFMF file's texels resampled along a smooth warp.

:func:`encoder.synth.tiled.tile_dfmf` repeats a small tile, so every texel row of
its ``SxV`` factor occurs many times and LZMA (inside ``.pwt`` files) finds the
repeats: a tiled stand-in flatters every size figure.  :func:`warp_dfmf` writes a
DFMF of ``width`` x ``height`` texels whose texel ``(x, y)`` takes the source's
``SxV`` row interpolated (bilinear, periodic in the source tile) at a warped,
non-periodic source coordinate ``q(x, y)`` (in source texels)::

    q = s R(theta) (x, y) + offset + sum_i a_i d_i sin(2 pi k_i . (x, y) / lambda_i + phi_i)

a rotation by ``theta`` and scale ``s`` plus ``terms`` low-frequency sine
displacements (wavelengths ``lambda_i`` = ``wavelength`` x 2^i x a random factor in
[0.8, 1.25], random unit directions ``k_i`` and ``d_i``, random phases ``phi_i``),
all drawn from ``seed`` (Python's :class:`random.Random`: the same seed gives the
same file on every machine and backend).  The amplitudes are set so that the
displacement's gradient is at most ``strength`` x ``s`` in norm: with ``strength``
< 1 the map is orientation-preserving with no folds, each output step moves between
``s (1 - strength)`` and ``s (1 + strength)`` source texels, and neighbouring texels
stay coherent like a real material's while the local rotation and scale drift
slowly over the image.  Sines of incommensurate frequencies never repeat, so no
two texels of the output share their rows (float rounding aside: checked by the
tests) and the map has no period.  Different seeds give distinct captures of the
same material.  The ``U`` factor (which does not depend on the texel) and the
singular values are the source's bytes; the rows are stored in the source's
scalar type, computed in float32.

Values: the DFMF colour models 0 (RGB) and 1 (YUV) decode linearly in the ``SxV``
rows, so every output value (each view, light and RGB channel) is the same convex
combination of four source texels' values and lies within the source's range of
that (view, light, channel) up to the rounding of the stored scalars.  For model 11
(log-YUV) this does not hold: ``log Y`` is interpolated (a weighted geometric mean
of ``Y``, within range), but the chroma is scaled by it, so RGB may leave the range.

With ``strength=0, rotation=0, scale=1, offset=(0, 0)`` the map is the identity and
the output is exactly :func:`~encoder.synth.tiled.tile_dfmf`'s.  Rows are computed
with Dr.Jit, all texels of a block of output rows at once, and written block by
block: memory is the source's factors plus one block.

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
>>> used = warp_dfmf(os.path.join(tmp, "t.btf"), os.path.join(tmp, "big.btf"), 7, 5, seed=3)
>>> round(used["rotation"], 1), round(used["scale"], 3)
(85.7, 0.886)
>>> big = open_btf(os.path.join(tmp, "big.btf"))
>>> big.width, big.height, abs(float(big.view(2).array[0]) - 0.45) < 1e-3
(7, 5, True)
"""

from __future__ import annotations

import math
import random
import struct

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats.dfmf_writer import dfmf_header_bytes
from pwt_mitsuba.formats.ubo2014 import UBO2014BTF
from pwt_mitsuba.formats.ubo2014_header import SCALARS

from .tiled import _Resized

__all__ = ["warp_dfmf", "Warp"]

#: lanes (texels x components) of one block of output rows
_BLOCK_LANES = 1 << 20


class Warp:
    """The map ``q(x, y)`` from output texels to source coordinates (source texels).

    Parameters are those of :func:`warp_dfmf`; ``None`` draws one from ``seed``
    (``rotation`` uniform in [0, 360) degrees, ``scale`` in [0.75, 1], ``offset``
    uniform in the tile).  ``params`` holds what was used.
    """

    def __init__(self, tile_w: int, tile_h: int, seed: int = 0, *, strength: float = 0.4,
                 wavelength: float | None = None, terms: int = 3, rotation=None, scale=None,
                 offset=None, path=None):
        rng = random.Random(int(seed))
        # every draw happens whatever is given, so that a parameter set by hand
        # leaves the others as the seed makes them
        d_rot = rng.uniform(0.0, 360.0)
        d_scale = rng.uniform(0.75, 1.0)
        d_off = (rng.uniform(0.0, tile_w), rng.uniform(0.0, tile_h))
        rotation = d_rot if rotation is None else float(rotation)
        scale = d_scale if scale is None else float(scale)
        offset = d_off if offset is None else tuple(float(o) for o in offset)
        wavelength = 2.0 * max(tile_w, tile_h) if wavelength is None else float(wavelength)
        strength, terms = float(strength), int(terms)
        bad = None
        if not all(math.isfinite(v) for v in (rotation, scale, strength, wavelength, *offset)):
            bad = "warp parameters must be finite"
        elif len(offset) != 2:
            bad = f"offset must be 2 numbers, not {offset!r}"
        elif scale <= 0:
            bad = f"scale must be > 0, not {scale:g}"
        elif strength < 0:
            bad = f"strength must be >= 0, not {strength:g}"
        elif wavelength <= 0:
            bad = f"wavelength must be > 0, not {wavelength:g}"
        elif terms < 0:
            bad = f"terms must be >= 0, not {terms}"
        if bad:
            raise BTFError(path, bad)
        self.waves = []                # (kx, ky, amplitude * dx, amplitude * dy, phase)
        for i in range(terms):
            lam = wavelength * 2.0 ** i * math.exp(rng.uniform(math.log(0.8), math.log(1.25)))
            a, b, ph = (rng.uniform(0.0, 2.0 * math.pi) for _ in range(3))
            amp = strength * scale * lam / (2.0 * math.pi * terms) if terms else 0.0
            f = 2.0 * math.pi / lam
            self.waves.append((f * math.cos(a), f * math.sin(a), amp * math.cos(b),
                               amp * math.sin(b), ph))
        t = math.radians(rotation)
        c, s = (1.0, 0.0) if rotation % 360.0 == 0.0 else (math.cos(t), math.sin(t))
        self.m = (scale * c, -scale * s, scale * s, scale * c)
        self.offset = offset
        self.params = {"seed": int(seed), "rotation": rotation, "scale": scale,
                       "offset": list(offset), "strength": strength, "wavelength": wavelength,
                       "terms": terms}

    def __call__(self, x, y):
        """Source coordinates (u, v) of output texels ``x``, ``y`` (Dr.Jit Floats)."""
        m00, m01, m10, m11 = self.m
        u = m00 * x + m01 * y + self.offset[0]
        v = m10 * x + m11 * y + self.offset[1]
        for kx, ky, ax, ay, ph in self.waves:
            w = dr.sin(kx * x + ky * y + ph)
            u, v = u + ax * w, v + ay * w
        return u, v


def _corners(q, n):
    """Periodic bilinear corners of coordinates ``q`` in a tile of ``n`` texels:
    (index0, index1, weight of index1)."""
    f = dr.floor(q)
    i0 = f - n * dr.floor(f / n)                       # in [0, n): exact (integers)
    i0 = dr.minimum(dr.maximum(i0, 0.0), n - 1.0)
    i1 = dr.select(i0 + 1.0 >= n, 0.0, i0 + 1.0)
    return C.UInt32(i0), C.UInt32(i1), q - f


def _block_rows(warp, sxv, w, h, width, y0, y1, k):
    """SxV rows of output texel rows y0..y1-1: a flat Float of (y1-y0)*width*k values."""
    n = (y1 - y0) * width
    t = dr.arange(C.UInt32, n)
    x = C.Float(t % width)
    y = C.Float(t // width + y0)
    u, v = warp(x, y)
    iu0, iu1, fu = _corners(u, w)
    iv0, iv1, fv = _corners(v, h)
    w00, w10 = (1.0 - fu) * (1.0 - fv), fu * (1.0 - fv)
    w01, w11 = (1.0 - fu) * fv, fu * fv
    rows = (iv0 * w + iu0, iv0 * w + iu1, iv1 * w + iu0, iv1 * w + iu1)
    dr.eval(rows, w00, w10, w01, w11)
    lane = dr.arange(C.UInt32, n * k)
    tex, comp = lane // k, lane % k
    out = dr.zeros(C.Float, n * k)
    for r, wt in zip(rows, (w00, w10, w01, w11)):
        src = dr.gather(C.Float, sxv, dr.gather(C.UInt32, r, tex) * k + comp)
        out = dr.fma(dr.gather(C.Float, wt, tex), src, out)
    dr.eval(out)
    return out


def warp_dfmf(src, out, width: int, height: int, seed: int = 0, *, strength: float = 0.4,
              wavelength: float | None = None, terms: int = 3, rotation=None, scale=None,
              offset=None) -> dict:
    """Write ``out``: the DFMF ``src`` resampled along a smooth warp to ``width`` x ``height``.

    Parameters
    ----------
    src, out : str
        Source DFMF file (any size; its texels are the periodic tile sampled) and output.
    width, height : int
        Texels of the output.
    seed : int
        Draws every parameter left at None, the waves' directions, phases and wavelengths.
    strength : float
        Largest gradient of the sine displacement relative to ``scale`` (0: a rigid map,
        default 0.4; below 1 the map has no folds).
    wavelength : float
        Shortest sine wavelength in output texels (default: twice the tile's larger side);
        term ``i`` has about ``wavelength * 2**i``.
    terms : int
        Number of sine displacements (default 3).
    rotation, scale, offset
        Rotation in degrees, scale (source texels per output texel) and offset (source
        texels, 2 numbers) of the rigid part; None: drawn from ``seed``.

    Returns the parameters used (:attr:`Warp.params`).  ``S`` and ``U`` keep the
    source's bytes; ``SxV`` row ``y * width + x`` is the source's rows interpolated at
    ``q(x, y)``, in the source's scalar type.  The colour model and component counts
    are the source's.
    """
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise BTFError(out, f"warped size {width} x {height} is empty")
    btf = UBO2014BTF(src)
    try:
        if btf.variant != "DFMF":
            raise BTFError(src, "warp_dfmf takes a DFMF file (this is FMF)")
        w, h = btf.width, btf.height
        warp = Warp(w, h, seed, strength=strength, wavelength=wavelength, terms=terms,
                    rotation=rotation, scale=scale, offset=offset, path=out)
        rows = btf.n_views * btf.n_lights
        fh = btf._fh
        with atomic_output(out, inputs=[src]) as tmp, open(tmp, "wb") as f:
            f.write(dfmf_header_bytes(_Resized(btf, width, height), btf.color_model,
                                      btf.components))
            for i, fac in enumerate(btf._factors):
                k, ss = fac["k"], fac["ss"]
                fh.seek(fac["u"] - k * ss)                  # S, then U: unchanged
                s_and_u = fh.read((k + rows * k) * ss)
                if len(s_and_u) != (k + rows * k) * ss:
                    raise BTFError(src, "file is truncated")
                sxv = btf._sxv_of(i).array                  # [w * h, k], float32
                f.write(struct.pack("<BIII", ss, k, rows, width * height))
                f.write(s_and_u)
                step = max(1, _BLOCK_LANES // (width * k))  # output rows per block
                for y0 in range(0, height, step):
                    y1 = min(height, y0 + step)
                    block = _block_rows(warp, sxv, w, h, width, y0, y1, k)
                    f.write(C.to_numpy(C.TensorXf(block)).astype(SCALARS[ss]).tobytes())
                btf._sxv.pop(i, None)                       # one channel's factor at a time
    finally:
        btf.close()
    return dict(warp.params)
