"""UBO2014 ``.btf`` files (Bonn BTF database): DFMF and FMF reader, DFMF writer.

The University of Bonn distributes its UBO2014 BTFs as matrix factorisations:
per (decorrelated) colour channel ``c`` the BTF matrix of ``rows = nL * nV``
(light-view pairs) by ``cols = W * H`` (texels) is stored as ``U_c`` (rows x
K_c) and ``SxV_c`` (cols x K_c, singular values folded in), so that::

    channel_c[lv, xy] = sum_k U_c[lv, k] * SxV_c[xy, k],  lv = v * nL + l,  xy = y * W + x

Supported on reading (chosen by content, not by extension):

* DFMF, signature ``!DFMF08FCR`` (or ``!DFMF08FC`` without the rotations
  block): one factorisation per channel, colour models 0 (RGB), 1 (YUV) and
  11 (log-YUV); scalars IEEE half, float32 or float64;
* FMF, signature ``!FMF12FCE`` / ``!FMF12FCER``: one factorisation shared by
  all channels (U row ``lv * C + c``), with the dynamic range reduction
  ``exp(value) - 1e-5`` when the header's ``drr`` field is non-zero.

Decoding runs per view: :meth:`UBO2014BTF.view` reads only that view's ``U``
rows (one seek), multiplies them with the cached ``SxV`` tensor by one
``dr.matmul`` per channel and converts the colours on whole images at once.
Values are never clamped (the data is HDR).  Row orientation: row ``y`` of the
view tensor is row ``y`` of ``xy = y * W + x`` -- no flip (like btflib and
pysmtb; ``btf.hh`` flips rows).

Every count and size of the header is checked against the file length before
anything is allocated, so a corrupt size field gives a :class:`BTFError`
instead of a huge allocation; the header's layout constants and its bounded reads
(signature, meta block, direction tables, image size, rotations) are in
:mod:`pwt_mitsuba.formats.ubo2014_header`.

Writing (:func:`write_dfmf`, re-exported here from
:mod:`pwt_mitsuba.formats.dfmf_writer`) produces ``!DFMF08FCR`` files from a
truncated SVD; :func:`dfmf_bytes` is the size of such a file.  The byte layout is
described in ``docs/formats-ubo2014.md``.

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 3, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((4, 2, 3, 3), 0.5), d, d, 3, 2)
>>> p = os.path.join(tempfile.mkdtemp(), "grey.btf")
>>> write_dfmf(b, p, components=2, progress=False)
>>> r = open_ubo2014(p)
>>> r.format, r.width, r.height, r.n_views
('ubo2014-dfmf', 3, 2, 4)
>>> abs(float(r.view(1).array[5]) - 0.5) < 1e-3
True
"""

from __future__ import annotations

import os

import drjit as dr

from .. import compute as C
from .. import limits as L
from ..btf import BTF
from ..errors import BTFError
from .dfmf_writer import dfmf_bytes, write_dfmf
from .ubo2014_header import (
    COLOR_MODELS,
    LOG_EPS,
    SCALARS,
    SIGNATURE_DFMF,
    UNSUPPORTED_MODELS,
    YUV_TO_RGB,
    Cursor,
    directions,
    image_size,
    meta_block,
    rotations,
    signature,
)

__all__ = ["UBO2014BTF", "open_ubo2014", "sniff", "write_dfmf", "dfmf_bytes", "COLOR_MODELS",
           "SIGNATURE_DFMF", "YUV_TO_RGB", "LOG_EPS"]


def _to_tensor(raw: bytes, scalar_size: int, shape):
    """Little-endian scalars (file bytes) -> float32 tensor (I/O boundary)."""
    import numpy as np
    a = np.frombuffer(raw, dtype=SCALARS[scalar_size])
    return C.from_numpy(a.reshape(shape))


# ---------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------
class UBO2014BTF(BTF):
    """A UBO2014 DFMF or FMF file, decoded one view at a time.

    Attributes beyond :class:`~pwt_mitsuba.btf.BTF`: ``variant`` (``"DFMF"`` or
    ``"FMF"``), ``color_model`` (DFMF), ``drr`` (FMF), ``components`` (K per
    factorisation), ``scalar_sizes``; the file's meta strings, ppmm, RGB scale
    and rotation count are in :attr:`meta`.
    """

    format = "ubo2014-dfmf"

    def __init__(self, path):
        path = os.fspath(path)
        size = L.check_regular_file(path).st_size       # a FIFO would block open()
        try:
            self._fh = open(path, "rb")
        except OSError as e:
            raise BTFError(path, f"cannot open: {e.strerror or e}") from None
        self._sxv = {}
        self._subset = (None, None)      # texels(): (texel indices, their SxV rows)
        try:
            self._parse(Cursor(self._fh, path, size))
        except BaseException:
            self._fh.close()
            raise

    # -- header -------------------------------------------------------------
    def _parse(self, cur: Cursor):
        """The whole header: signature, meta block, directions, image size, rotations,
        then the factorisations' layout (nothing of the factors is read)."""
        path = cur.path
        variant, has_rot, meta = signature(cur)
        cosine = meta_block(cur, meta)
        view_dirs, light_dirs = directions(cur)
        width, height = image_size(cur, len(light_dirs))
        if has_rot:
            rotations(cur, meta)
        rows, cols = len(light_dirs) * len(view_dirs), width * height
        if variant == "DFMF":
            self._parse_dfmf(cur, meta, rows, cols, 3)
        else:
            self._parse_fmf(cur, meta, rows, cols, 3)
        if cur.left != 0:
            raise BTFError(path, f"{cur.left} unexpected bytes after the end of the data "
                                 f"(corrupt size field?)")
        super().__init__(path=path, name=os.path.splitext(os.path.basename(path))[0],
                         width=width, height=height, view_dirs=view_dirs,
                         light_dirs=light_dirs, cosine_included=cosine, meta=meta)
        self.variant = variant
        self.format = "ubo2014-" + variant.lower()

    def _factor(self, cur, what, rows_expected, cols_expected, scalar_size, k):
        """Locate S, U, SxV of one factorisation; returns its layout dict."""
        path = cur.path
        if scalar_size not in SCALARS:
            raise BTFError(path, f"{what}: unsupported scalar size {scalar_size} "
                                 f"(expected 2, 4 or 8 bytes)")
        k2, rows, cols = cur.unpack("III", f"{what} sizes")
        if k is not None and k2 != k:
            raise BTFError(path, f"{what}: component counts disagree ({k} and {k2})")
        if k2 == 0:
            raise BTFError(path, f"{what}: 0 components")
        if rows != rows_expected:
            raise BTFError(path, f"{what}: U has {rows} rows but the direction tables give "
                                 f"{rows_expected}")
        if cols != cols_expected:
            raise BTFError(path, f"{what}: SxV has {cols} rows but the image size gives "
                                 f"{cols_expected}")
        nbytes = (k2 + rows * k2 + cols * k2) * scalar_size
        cur.need(nbytes, f"{what} ({k2} components, {scalar_size}-byte scalars)")
        L.check_elements(path, f"{what}: SxV ({cols} texels x {k2} components)", cols * k2)
        L.check_alloc(path, f"{what}: SxV ({cols} texels x {k2} components, float32)",
                      cols * k2 * 4)
        s_off = cur.pos
        u_off = s_off + k2 * scalar_size
        v_off = u_off + rows * k2 * scalar_size
        cur.fh.seek(s_off + nbytes)
        return {"k": k2, "ss": scalar_size, "u": u_off, "sxv": v_off, "cols": cols,
                "what": what}

    def _parse_dfmf(self, cur, meta, rows, cols, n_channels):
        path = cur.path
        max_k = cur.u32("maximum component count")
        model = cur.i32("colour model")
        mean = cur.unpack("3f", "colour mean")
        matrix = cur.unpack("9f", "colour matrix")
        if model not in COLOR_MODELS:
            known = UNSUPPORTED_MODELS.get(model)
            raise BTFError(path, f"colour model {model}"
                                 f"{' (' + known + ')' if known else ''} is not supported "
                                 f"(supported: " + ", ".join(f"{k} {v}" for k, v in
                                                             COLOR_MODELS.items()) + ")")
        self._factors = []
        for c in range(n_channels):
            ss = cur.u8(f"scalar size of channel {c}")
            f = self._factor(cur, f"channel {c}", rows, cols, ss, None)
            if f["k"] > max_k:
                raise BTFError(path, f"channel {c} has {f['k']} components, more than the "
                                     f"header's maximum {max_k}")
            self._factors.append(f)
        self.color_model = model
        self.drr = 0
        self.components = [f["k"] for f in self._factors]
        self.scalar_sizes = [f["ss"] for f in self._factors]
        meta.update(color_model=model, color_model_name=COLOR_MODELS[model],
                    color_mean=list(mean), color_matrix=list(matrix),
                    components=list(self.components), scalar_sizes=list(self.scalar_sizes))

    def _parse_fmf(self, cur, meta, rows, cols, n_channels):
        path = cur.path
        hv = cur.u8("FMF header version")
        if hv >= 3:
            raise BTFError(path, f"FMF header version {hv} is newer than this reader (<= 2)")
        drr = cur.u32("dynamic range reduction flag") if hv >= 1 else 0
        if hv >= 2:
            hw, hh = cur.unpack("II", "height map size")
            cur.skip(2 * hw * hh, f"{hw} x {hh} height map")
            meta["height_map_size"] = [hw, hh]
        k = cur.u32("component count")
        ss = cur.u8("scalar size")
        f = self._factor(cur, "FMF factorisation", rows * n_channels, cols, ss, k)
        self._factors = [f]
        self.color_model = 0
        self.drr = drr
        self.components = [f["k"]]
        self.scalar_sizes = [f["ss"]]
        meta.update(fmf_header_version=hv, drr=drr, components=[f["k"]],
                    scalar_sizes=[f["ss"]])

    # -- data ---------------------------------------------------------------
    def _read_block(self, off, count, ss, shape, what):
        try:
            self._fh.seek(off)
            raw = self._fh.read(count * ss)
        except OSError as e:
            raise BTFError(self.path, f"{what} cannot be read ({e.strerror or e})") from None
        if len(raw) != count * ss:
            raise BTFError(self.path, f"file is truncated (in {what})")
        t = _to_tensor(raw, ss, shape)
        if not C.all_finite(t):
            raise BTFError(self.path, f"{what} holds NaN or Inf values (file is corrupt)")
        return t

    def _sxv_of(self, i):
        t = self._sxv.get(i)
        if t is None:
            f = self._factors[i]
            t = self._read_block(f["sxv"], f["cols"] * f["k"], f["ss"], (f["cols"], f["k"]),
                                 f"SxV of {f['what']}")
            dr.eval(t)
            self._sxv[i] = t
        return t

    def factors(self) -> dict:
        """The file's factorisations as float32 tensors (for renderers that evaluate them).

        Returns a dict with ``variant`` (``"DFMF"`` or ``"FMF"``), ``color_model``
        (0, 1 or 11; FMF: 0), ``drr`` (FMF's dynamic range reduction flag: values are
        ``exp(x) - LOG_EPS``; 0 for DFMF), ``interleave`` (channels per factorisation:
        1 for DFMF, 3 for FMF, whose U row ``lv * 3 + c`` belongs to channel ``c``)
        and ``factors``: one ``(U, SxV)`` pair per factorisation (3 for DFMF, one per
        decorrelated channel; 1 for FMF), ``U`` of shape ``[rows * interleave, K]``
        (row ``lv = v * nL + l``) and ``SxV`` ``[W * H, K]`` (row ``xy = y * W + x``),
        so that channel value = ``U[lv * interleave + c] . SxV[xy]``.  Read with the
        bounded reader (NaN / Inf is a :class:`BTFError`); nothing is kept.
        """
        out = []
        for i, f in enumerate(self._factors):
            k, ss = f["k"], f["ss"]
            rows = (f["sxv"] - f["u"]) // (k * ss)
            u = self._read_block(f["u"], rows * k, ss, (rows, k), f"U of {f['what']}")
            sxv = self._sxv.get(i)
            if sxv is None:
                sxv = self._read_block(f["sxv"], f["cols"] * k, ss, (f["cols"], k),
                                       f"SxV of {f['what']}")
            out.append((u, sxv))
        return {"variant": self.variant, "color_model": self.color_model, "drr": self.drr,
                "interleave": 1 if self.variant == "DFMF" else 3, "factors": out}

    def _rows(self, i, first, count, sxv=None):
        """``count`` rows of U of factorisation ``i`` from row ``first`` times SxV^T
        (``sxv``: rows of SxV, default all of them)."""
        f = self._factors[i]
        k, ss = f["k"], f["ss"]
        u = self._read_block(f["u"] + first * k * ss, count * k, ss, (count, k),
                             f"U of {f['what']} (rows {first}..{first + count - 1})")
        return dr.matmul(u, self._sxv_of(i) if sxv is None else sxv, Bt=True)  # [count, cols]

    def _read_view(self, v):
        t = self._decode(v, None, self.width * self.height)
        t = dr.reshape(C.TensorXf, t, (self.n_lights, self.height, self.width, 3))
        dr.eval(t)
        return t

    def _decode(self, v, sxv, cols):
        """View ``v`` at ``cols`` texels (``sxv``: their SxV rows per factorisation, or
        None for all texels): a tensor ``[n_lights, cols, 3]``."""
        nl = self.n_lights
        if self.variant == "DFMF":
            c0, c1, c2 = (self._rows(c, v * nl, nl, None if sxv is None else sxv[c])
                          for c in range(3))
            rgb = _decode_colors(self.color_model, c0, c1, c2)
            return dr.stack(rgb, axis=-1)  # [nl, cols, 3]
        x = self._rows(0, v * nl * 3, nl * 3, None if sxv is None else sxv[0])  # row l*3+c
        if self.drr:
            x = dr.exp(x) - LOG_EPS
        return dr.transpose(dr.reshape(C.TensorXf, x, (nl, 3, cols)), (0, 2, 1))

    def texels(self, i: int, index: list):
        """Texels ``index`` of view ``i`` from the factors: the U rows of the view times
        the SxV rows of those texels only (:meth:`BTF.texels`)."""
        i = self._view_index(i)
        key = tuple(index)
        if self._subset[0] != key:
            rows = C.UInt32(list(index))
            subs = []
            for j, f in enumerate(self._factors):
                full = self._sxv.get(j)
                if full is None:       # read, gather, drop: the subset is all that stays
                    full = self._read_block(f["sxv"], f["cols"] * f["k"], f["ss"],
                                            (f["cols"], f["k"]), f"SxV of {f['what']}")
                k = f["k"]
                lane = dr.arange(C.UInt32, len(index) * k)
                sub = dr.gather(C.Float, full.array, dr.gather(C.UInt32, rows, lane // k) * k
                                + lane % k)
                subs.append(C.TensorXf(sub, shape=(len(index), k)))
                del full
            dr.eval(subs)
            self._subset = (key, subs)
        t = self._decode(i, self._subset[1], len(index))
        dr.eval(t)
        if not C.all_finite(t):
            raise BTFError(self.path, f"view {i}: the factors decode to non-finite (NaN/Inf) "
                                      f"values")
        return t

    def close(self):
        if not self._fh.closed:
            self._fh.close()


def _decode_colors(model, c0, c1, c2):
    """Decorrelated channels (tensors) -> (R, G, B) tensors, never clamped."""
    if model == 0:
        return c0, c1, c2
    if model == 11:
        y = dr.exp(c0) - LOG_EPS
        c1 = c1 * (y + LOG_EPS)
        c2 = c2 * (y + LOG_EPS)
        c0 = y
    m = YUV_TO_RGB
    return tuple(m[r][0] * c0 + m[r][1] * c1 + m[r][2] * c2 for r in range(3))


def open_ubo2014(path) -> UBO2014BTF:
    """Open a UBO2014 ``.btf`` file (DFMF or FMF)."""
    return UBO2014BTF(path)


def sniff(path, head) -> bool:
    """A UBO2014 file (or one of the variants the reader names when refusing it):
    ``head``, its first bytes, starts with a UBO2014 signature."""
    return head is not None and (head.startswith(b"!DFMF08FC") or head.startswith(b"!FMF")
                                 or head.startswith(b"!PVF06FC")
                                 or head.startswith(b"!BDIF06R2"))
