"""Polynomial Texture Map baseline (Malzbender, Gelb, Wolters 2001) -> ``.pwt``.

Per view, every texel's light dependence is fitted with the biquadratic
``L(lu, lv) = a0 lu^2 + a1 lv^2 + a2 lu lv + a3 lu + a4 lv + a5`` in the light
vector's (x, y) (not the paraboloid map), by the SVD pseudo-inverse of the
(n_lights x 6) design matrix (:func:`encoder.fit.ptm_pinv`) -- one
``dr.matmul`` per view.  Coefficients are stored as bytes with one float scale
and one integer bias per coefficient and view, decoded as
``scale * (byte - bias)`` like HP's PTM 1.2 files:

* ``ptm-rgb``: 6 coefficients per channel, 18 bytes per texel per view;
* ``ptm-lrgb``: 6 luminance coefficients (luminance = mean of R, G, B) and a
  per-texel RGB colour (least-squares ratio of the colour to the fitted
  luminance, 8 bits with one scale per view), 9 bytes per texel per view.

The result is stored in a ``.pwt`` container (kinds ``ptm-rgb``/``ptm-lrgb``,
no entropy coding) so the Mitsuba plugin renders it; :func:`export_hp_ptm`
writes one view as an HP PTM 1.2 file.

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((15, 4, 4, 3), 0.5), d, d, 4, 4)
>>> p = os.path.join(tempfile.mkdtemp(), "x.pwt")
>>> r = encode_ptm(b, p, progress=False)
>>> from pwt_mitsuba.container import view_bytes
>>> r["bytes"] - r["header_bytes"] == 15 * view_bytes(48 + 18 * 16)
True
"""

from __future__ import annotations

import os

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.container import fixed_bytes
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.kinds import ptm_block, ptm_header
from pwt_mitsuba.pwtfile import header_bytes, write_pwt
from pwt_mitsuba.sampling import light_table

from .fit import fit_view, ptm_design, ptm_pinv

__all__ = ["encode_ptm", "ptm_view_blocks", "export_hp_ptm", "PTM_KINDS", "ptm_rgb_bytes"]

PTM_KINDS = ("ptm-rgb", "ptm-lrgb")


def ptm_rgb_bytes(btf: BTF) -> int:
    """Size of an RGB-PTM of ``btf``: 18 bytes per texel per view (the reference of
    ``--ratio`` and of every ``ratio_vs_ptm_rgb``)."""
    return 18 * btf.width * btf.height * btf.n_views


def _quantise_rows(c, n_per):
    """Bytes and (scale, bias) per coefficient row of c [6, n_per] (flat)."""
    k = dr.arange(C.UInt32, 6 * n_per) // n_per
    lo = dr.block_reduce(dr.ReduceOp.Min, c, n_per)
    hi = dr.block_reduce(dr.ReduceOp.Max, c, n_per)
    dr.eval(lo, hi)
    lo_h, hi_h = C.to_numpy(lo, "float64").tolist(), C.to_numpy(hi, "float64").tolist()
    scales, biases = [], []
    for a, b in zip(lo_h, hi_h):
        a, b = min(a, 0.0), max(b, 0.0)          # range holds 0: bias in 0..255 as in HP files
        s = (b - a) / 255.0 if b > a else 1e-30
        bias = int(round(-a / s))
        scales.append(float(C.Float(s)[0]))   # float32, as stored
        biases.append(bias)
    sc = dr.gather(C.Float, C.Float(scales), k)
    bi = dr.gather(C.Float, C.Float([float(b) for b in biases]), k)
    q = dr.clip(dr.round(c / sc + bi), 0.0, 255.0)
    return q, scales, biases


def ptm_view_blocks(view, lights, kind="ptm-rgb"):
    """Encode one view tensor [L, H, W, 3] measured at ``lights`` as a PTM block (bytes)."""
    P = ptm_pinv(lights)
    L, H, W, _ = view.shape
    hw = H * W
    if kind == "ptm-rgb":
        c = fit_view(P, view)                                         # [6, hw*3]
        # reorder [6][hw][3] -> [3][hw][6] for storage; quantise per coefficient row
        q, scales, biases = _quantise_rows(c.array, hw * 3)
        p = dr.arange(C.UInt32, 18 * hw)
        ch = p // (6 * hw)
        r = p - ch * (6 * hw)
        t = r // 6
        k = r - t * 6
        qb = dr.gather(C.Float, q, k * (hw * 3) + t * 3 + ch)
        return ptm_block(scales, biases, C.to_numpy(qb, "uint8").tobytes())
    if kind != "ptm-lrgb":
        raise BTFError(None, f"unknown PTM kind {kind!r}; use ptm-rgb or ptm-lrgb")
    y = view.array
    p = dr.arange(C.UInt32, L * hw)
    lum = (dr.gather(C.Float, y, p * 3) + dr.gather(C.Float, y, p * 3 + 1)
           + dr.gather(C.Float, y, p * 3 + 2)) * (1.0 / 3.0)
    cl = fit_view(P, C.TensorXf(lum, shape=(L, H, W, 1)))             # [6, hw]
    q, scales, biases = _quantise_rows(cl.array, hw)
    # fitted luminance from the *quantised* coefficients, then colour ratio per texel
    kk = dr.arange(C.UInt32, 6 * hw) // hw
    deq = (q - dr.gather(C.Float, C.Float([float(b) for b in biases]), kk)) \
        * dr.gather(C.Float, C.Float(scales), kk)
    Lhat = dr.matmul(ptm_design(lights), C.TensorXf(deq, shape=(6, hw)))      # [L, hw]
    num = []
    li = dr.arange(C.UInt32, L * hw)
    lh = Lhat.array
    den = dr.block_sum(dr.gather(C.Float, lh * lh, _transpose_idx(L, hw)), L)
    for ch in range(3):
        yc = dr.gather(C.Float, y, li * 3 + ch)
        num.append(dr.block_sum(dr.gather(C.Float, yc * lh, _transpose_idx(L, hw)), L))
    rgb = [dr.maximum(n_ / dr.maximum(den, 1e-20), 0.0) for n_ in num]
    mx = dr.max(dr.maximum(dr.maximum(rgb[0], rgb[1]), rgb[2]))
    dr.eval(mx, *rgb)
    rgb_scale = max(float(mx[0]), 1e-12)
    t = dr.arange(C.UInt32, 3 * hw)
    comp = t % 3
    tex = t // 3
    val = dr.select(comp == 0, dr.gather(C.Float, rgb[0], tex),
                    dr.select(comp == 1, dr.gather(C.Float, rgb[1], tex),
                              dr.gather(C.Float, rgb[2], tex)))
    rb = dr.clip(dr.round(val * (255.0 / rgb_scale)), 0.0, 255.0)
    # luminance bytes [hw][6]
    pp = dr.arange(C.UInt32, 6 * hw)
    tt = pp // 6
    lb = dr.gather(C.Float, q, (pp - tt * 6) * hw + tt)
    return ptm_block(scales, biases, C.to_numpy(lb, "uint8").tobytes(), rgb_scale=rgb_scale,
                     rgb_bytes=C.to_numpy(rb, "uint8").tobytes())


def _transpose_idx(L, hw):
    """Index turning [L][hw] into [hw][L] order."""
    p = dr.arange(C.UInt32, L * hw)
    t = p // L
    return (p - t * L) * hw + t


def encode_ptm(btf: BTF, path, *, kind="ptm-rgb", progress=True, inputs=()) -> dict:
    """Encode ``btf`` as a PTM baseline into a ``.pwt`` file; returns a report dict."""
    if kind not in PTM_KINDS:
        raise BTFError(path, f"unknown PTM kind {kind!r}; use ptm-rgb or ptm-lrgb")
    hdr = ptm_header(name=btf.name, width=btf.width, height=btf.height,
                     view_dirs=btf.view_dirs, light_dirs=btf.light_dirs, kind=kind,
                     cosine_included=btf.cosine_included, meta=dict(btf.meta, encoder=kind),
                     sampling=light_table(btf, progress=progress))
    prog = Progress(btf.n_views, f"pwt-encode: {kind}", enabled=progress)

    def blocks():
        for i in range(btf.n_views):
            b = ptm_view_blocks(btf.view(i), btf.light_dirs, kind)
            prog.update()
            yield b

    size = write_pwt(path, hdr, blocks(), inputs=[btf.path, *inputs])
    hb = fixed_bytes(len(header_bytes(hdr)))       # the container without its views
    return {"path": os.fspath(path), "kind": kind, "bytes": size, "header_bytes": hb,
            "ptm_rgb_bytes": ptm_rgb_bytes(btf)}


def export_hp_ptm(btf: BTF, view: int, path, *, kind="ptm-rgb", inputs=()) -> None:
    """Write view ``view`` of ``btf`` as an HP PTM 1.2 file (``PTM_FORMAT_RGB``/``_LRGB``).

    Text header ``PTM_1.2``, the format name, ``width height``, 6 scales,
    6 biases, then the bytes: RGB -- three planes (R, G, B) of 6 coefficients
    per texel; LRGB -- 6 luminance coefficients per texel, then 3 RGB bytes per
    texel.  Scanlines run bottom to top, as in HP's files.  Linear values are
    written as they are (no gamma), so RTI viewers show them darker than an
    sRGB rendering.
    """
    if not 0 <= int(view) < btf.n_views:
        raise BTFError(path, f"--export-ptm view {view} out of range [0, {btf.n_views})")
    import struct
    blk = ptm_view_blocks(btf.view(int(view)), btf.light_dirs, kind)
    W, H, hw = btf.width, btf.height, btf.width * btf.height
    scales = struct.unpack_from("<6f", blk, 0)
    biases = struct.unpack_from("<6i", blk, 24)
    import numpy as np
    if kind == "ptm-rgb":
        planes = np.frombuffer(blk, dtype=np.uint8, offset=48).reshape(3, H, W, 6)[:, ::-1]
        body = planes.tobytes()
        fmt = "PTM_FORMAT_RGB"
    else:
        lum = np.frombuffer(blk, dtype=np.uint8, offset=52, count=6 * hw).reshape(H, W, 6)[::-1]
        rgb = np.frombuffer(blk, dtype=np.uint8, offset=52 + 6 * hw).reshape(H, W, 3)[::-1]
        body = lum.tobytes() + rgb.tobytes()
        fmt = "PTM_FORMAT_LRGB"
    if any(not 0 <= b <= 255 for b in biases):
        raise BTFError(path, f"a PTM bias ({biases}) falls outside 0..255, which HP PTM "
                             f"readers do not accept")
    head = (f"PTM_1.2\n{fmt}\n{W} {H}\n" + " ".join(f"{s:.8g}" for s in scales) + "\n"
            + " ".join(str(b) for b in biases) + "\n").encode("ascii")
    with atomic_output(path, inputs=[btf.path, *inputs]) as tmp:
        with open(tmp, "wb") as f:
            f.write(head)
            f.write(body)
