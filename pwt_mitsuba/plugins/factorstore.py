"""A factorised BTF (UBO2014 DFMF or FMF) evaluated at a lookup, from its factors.

A UBO2014 file stores per colour channel ``c`` the matrix factorisation
``channel_c[lv, xy] = U_c[lv] . SxV_c[xy]`` (``lv = view * n_lights + light``,
``xy = y * W + x``).  Decoding it into raw texels would need
``n_views * n_lights * H * W * 8`` bytes (27 GB for a 400 x 400 x 151 x 151
capture), so the ``btf`` BSDF can instead keep the factors and form the dot
products per lookup: :class:`FactorStore` holds about the factors' size.

Storage: two :class:`~pwt_mitsuba.plugins.texelstore.HalfRows` tables of half
floats (each with its own power-of-two scale), one *record* per row:

* ``U``: record ``lv`` = the U rows of all channels side by side (DFMF:
  ``U_0[lv] | U_1[lv] | U_2[lv]``, ``K_0 + K_1 + K_2`` values; FMF: its rows
  ``lv * 3 + c``, already adjacent, ``3 K`` values);
* ``SxV``: record ``xy`` = ``SxV_0[xy] | SxV_1[xy] | SxV_2[xy]`` (DFMF) or
  the one shared ``SxV[xy]`` (FMF, ``K`` values).

Channel ``c`` reads its segment of a record with the packet gathers of
:class:`~pwt_mitsuba.plugins.packets.WordParts` (JIT variants; scalar
variants slice the host array).

A lookup gets the 9 direction corners ``(lv, w_view * w_light)`` from the
caller and takes the 4 bilinear texel corners from
:func:`~pwt_mitsuba.plugins.footprint.bilinear_footprint`, the same corners
and weights as the raw store.  Then

* **linear colour models** (0 RGB, 1 YUV, FMF without dynamic range
  reduction): the value is bilinear in the U and SxV rows, so per channel the
  4 SxV segments are blended first (``4 K_c`` multiply-adds), then dotted with
  the 9 U segments (``9 K_c``), weighted by the direction weights; YUV -> RGB
  is applied to the blended channels;
* **non-linear ones** (11 log-YUV, FMF with ``drr``): every one of the 9 x 4
  corners is decoded to RGB first (``exp`` per corner), exactly as the raw
  store holds decoded texels, and the decoded values are blended
  (``36 (K_0 + K_1 + K_2)`` multiply-adds and 36 or 108 ``exp``).

The result is not clamped (the caller applies ``max(., 0)`` as for raw data).

Scales: a JIT-widened half is its stored value times 2^-112 (see
:func:`~pwt_mitsuba.plugins.halffloat.widen_half`).  SxV values are brought to
their stored magnitude (times 2^112, folded into the bilinear weights), U
values stay widened, so every product is the product of two stored halves
times 2^-112 (normal float32 down to 2^-42 of the largest), and the two
tables' scales and the remaining 2^112 are applied once per channel.

Example
-------
>>> import mitsuba as mi
>>> mi.set_variant("scalar_rgb")
>>> from pwt_mitsuba import compute as C
>>> u = C.TensorXf(C.Float([1.0, 0.0, 0.5, 0.5]), shape=(2, 2))      # 2 (view, light) rows
>>> sxv = C.TensorXf(C.Float([2.0, 4.0]), shape=(1, 2))              # 1 texel
>>> fac = {"variant": "DFMF", "color_model": 0, "drr": 0, "interleave": 1,
...        "factors": [(u, sxv)] * 3}
>>> store = FactorStore(fac, rows=2, width=1, height=1)
>>> [float(x) for x in store.lookup([(1, 1.0)], 0.5, 0.5)]      # 0.5 * 2 + 0.5 * 4
[3.0, 3.0, 3.0]
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..formats.ubo2014 import LOG_EPS, YUV_TO_RGB
from .footprint import (bilinear_footprint, bilinear_footprint_scalar, stochastic_footprint,
                        stochastic_footprint_scalar)
from .halffloat import HALF_SCALE, widen_half
from .packets import WordParts
from .texelstore import HalfRows

__all__ = ["FactorStore"]

#: the power of two split off the output factor (keeps both multipliers in float32 range)
_SPLIT = 2.0 ** 56


def _record_bytes(records: int, values: int, jit: bool) -> int:
    """Bytes of a :class:`HalfRows` table of ``records`` rows of ``values`` halves."""
    words = (values + 1) // 2
    if not jit:
        return records * words * 4
    return records * sum(p.width for p in WordParts.plan(words)) * 4


class FactorStore:
    """The factors of a UBO2014 BTF as half-float records, evaluated per lookup.

    ``fac`` is :meth:`pwt_mitsuba.formats.ubo2014.UBO2014BTF.factors`' dict;
    ``rows`` = ``n_views * n_lights``; ``width`` x ``height`` texels.  Raises
    ``ValueError`` for factors that do not fit these sizes or whose magnitudes
    cannot be scaled into float32.
    """

    def __init__(self, fac: dict, rows: int, width: int, height: int):
        self.rows, self.width, self.height = rows, width, height
        self.cols = width * height
        self.color_model, self.drr = int(fac["color_model"]), int(fac["drr"])
        self.interleave = int(fac["interleave"])
        pairs = list(fac["factors"])
        self.variant = fac.get("variant", "DFMF" if self.interleave == 1 else "FMF")
        if self.interleave == 1:
            if len(pairs) != 3:
                raise ValueError(f"factor store: {len(pairs)} factorisations, 3 expected")
        elif self.interleave != 3 or len(pairs) != 1:
            raise ValueError(f"factor store: interleave {self.interleave} with "
                             f"{len(pairs)} factorisations (expected 1 with 3 or 3 with 1)")
        for u, sxv in pairs:
            k = u.shape[1]
            if tuple(u.shape) != (rows * self.interleave, k) or tuple(sxv.shape) != (self.cols, k):
                raise ValueError(f"factor store: U {tuple(u.shape)} and SxV {tuple(sxv.shape)} "
                                 f"do not fit {rows} rows x {self.cols} texels")
        self.components = [u.shape[1] for u, _ in pairs]
        self.jit = dr.is_jit_v(mi.Float)
        # channel segments (first value, count) inside a U record and an SxV record
        if self.interleave == 1:
            ks = self.components
            offs = [0, ks[0], ks[0] + ks[1]]
            self.seg_u = self.seg_v = [(offs[c], ks[c]) for c in range(3)]
            n_u = n_v = sum(ks)
        else:
            k = self.components[0]
            self.seg_u = [(c * k, k) for c in range(3)]
            self.seg_v = [(0, k)] * 3
            n_u, n_v = 3 * k, k
        # U records: DFMF channels side by side; FMF rows lv * 3 + c are adjacent already
        if self.interleave == 1:
            u_all = dr.concat([u for u, _ in pairs], axis=1)
            v_all = dr.concat([s for _, s in pairs], axis=1)
        else:
            u_all, v_all = pairs[0]
        del pairs
        self.u = HalfRows(u_all.array, rows, n_u)
        del u_all
        self.v = HalfRows(v_all.array, self.cols, n_v)
        del v_all
        # SxV blended at its stored magnitude (the weights carry 2^112 in JIT variants),
        # U widened: a channel value is dot * out_a * out_b
        self.v_weight = HALF_SCALE if self.jit else 1.0
        out = self.u.scale * self.v.scale * (HALF_SCALE if self.jit else 1.0)
        self.out_a = _SPLIT if self.jit else 1.0
        self.out_b = out / self.out_a
        if not (2.0 ** -120 < self.out_b < 2.0 ** 120):
            raise ValueError(f"factor store: factor magnitudes out of range (scales "
                             f"{self.u.scale:g} and {self.v.scale:g})")
        self.linear = self.color_model in (0, 1) and not self.drr
        self.matrix = YUV_TO_RGB if self.color_model in (1, 11) else None

    # -- sizes ---------------------------------------------------------------
    @staticmethod
    def estimate(components, interleave: int, rows: int, cols: int, jit: bool):
        """``(render bytes, peak bytes while building, largest array in elements)`` of a
        store with ``components`` (K per factorisation), from header fields alone."""
        if interleave == 1:
            n_u = n_v = sum(components)
        else:
            n_u, n_v = 3 * components[0], components[0]
        render = _record_bytes(rows, n_u, jit) + _record_bytes(cols, n_v, jit)
        values = rows * n_u + cols * n_v
        # float32 factors as read, their concatenation, the half bits and word copies
        peak = render + values * 12
        return render, peak, max(rows * n_u, cols * n_v)

    def nbytes(self) -> int:
        """Render-time bytes: the two half-float tables (with packet padding)."""
        return self.u.nbytes() + self.v.nbytes()

    # -- reading ---------------------------------------------------------------
    def _segment(self, table, record, first: int, count: int, active):
        """Values ``first .. first + count - 1`` of ``record`` (JIT: widened halves)."""
        if self.jit:
            g0, g1 = first // 2, (first + count + 1) // 2
            words = table.data.read(record, lambda g: g0 <= g < g1, active)
            return [widen_half(words[(first + j) // 2], (first + j) % 2 == 1)
                    for j in range(count)]
        i = int(record) * 2 * table.words + first
        return table.data[i:i + count]

    def _fma(self, a, b, c):
        return dr.fma(a, b, c) if self.jit else a * b + c

    def _dot(self, a, b):
        acc = a[0] * b[0]
        for j in range(1, len(a)):
            acc = self._fma(a[j], b[j], acc)
        return acc

    def _texels(self, u, v, rnd=None):
        if rnd is not None:                     # filter_type stochastic: one texel
            if self.jit:
                return stochastic_footprint(u, v, self.width, self.height, 0, rnd)
            return stochastic_footprint_scalar(u, v, self.width, self.height, 0, rnd)
        if self.jit:
            return bilinear_footprint(u, v, self.width, self.height)
        return bilinear_footprint_scalar(u, v, self.width, self.height)

    # -- the value ---------------------------------------------------------------
    def lookup(self, corners, u, v, active=True, rnd=None):
        """``[R, G, B]`` at texture position ``(u, v)`` in [0, 1)^2 (bilinear, periodic).

        ``corners``: ``(lv, weight)`` pairs of (view, light) records, ``lv = view *
        n_lights + light`` (the 3 x 3 direction corners with ``w_view * w_light``, or
        one chosen corner with weight 1).  ``rnd = (rx, ry)`` (``filter_type``
        stochastic): one texel chosen by its bilinear weight, so one U row and one
        SxV row are read.  Not clamped.
        """
        texels = self._texels(u, v, rnd)
        if self.linear:
            return self._linear(corners, texels, active)
        return self._per_corner(corners, texels, active)

    def _linear(self, corners, texels, active):
        blended = {}
        chans = []
        for (ou, k), (ov, _) in zip(self.seg_u, self.seg_v):
            vb = blended.get(ov)
            if vb is None:                     # blend the 4 SxV segments (FMF: shared)
                vb = [None] * k
                for t, wt in texels:
                    ws = wt * self.v_weight
                    vals = self._segment(self.v, t, ov, k, active)
                    for j in range(k):
                        vb[j] = vals[j] * ws if vb[j] is None else self._fma(vals[j], ws, vb[j])
                blended[ov] = vb
            acc = None
            for r, wr in corners:
                d = self._dot(self._segment(self.u, r, ou, k, active), vb)
                acc = d * wr if acc is None else self._fma(d, wr, acc)
            chans.append(acc * self.out_a * self.out_b)
        return self._to_rgb(chans)

    def _per_corner(self, corners, texels, active):
        """Decode each of the texel x direction corners, then blend (log-YUV, FMF drr)."""
        corners = list(corners)
        acc = [None] * 3
        for t, wt in texels:
            dots = [[None] * 3 for _ in corners]
            rows = {}                           # SxV segments of this texel (FMF: one, shared)
            for c, ((ou, k), (ov, _)) in enumerate(zip(self.seg_u, self.seg_v)):
                vt = rows.get(ov)
                if vt is None:
                    vt = rows[ov] = [x * self.v_weight
                                     for x in self._segment(self.v, t, ov, k, active)]
                for j, (r, _) in enumerate(corners):
                    d = self._dot(self._segment(self.u, r, ou, k, active), vt)
                    dots[j][c] = d * self.out_a * self.out_b
            for j, (_, wr) in enumerate(corners):
                x0, x1, x2 = dots[j]
                if self.color_model == 11:      # Y = exp(c0) - eps, U = c1 (Y + eps), ...
                    e = dr.exp(x0)
                    vals = (e - LOG_EPS, x1 * e, x2 * e)
                else:                           # FMF drr: exp(x) - eps per channel
                    vals = (dr.exp(x0) - LOG_EPS, dr.exp(x1) - LOG_EPS, dr.exp(x2) - LOG_EPS)
                w = wt * wr
                for c in range(3):
                    acc[c] = vals[c] * w if acc[c] is None else self._fma(vals[c], w, acc[c])
        return self._to_rgb(acc)

    def _to_rgb(self, chans):
        """Blended decorrelated channels -> RGB (YUV -> RGB is linear, so it commutes
        with the blend)."""
        if self.matrix is None:
            return chans
        m = self.matrix
        out = []
        for r in range(3):
            x = None
            for c in range(3):
                if m[r][c] == 0.0:
                    continue
                x = chans[c] * m[r][c] if x is None else self._fma(chans[c], m[r][c], x)
            out.append(x)
        return out

    def __repr__(self):
        ks = "+".join(str(k) for k in self.components)
        model = {0: "RGB", 1: "YUV", 11: "log-YUV"}.get(self.color_model, str(self.color_model))
        kind = (f"FMF{' drr' if self.drr else ''}" if self.interleave == 3 else f"DFMF {model}")
        return (f"FactorStore[{kind}, K = {ks}, {self.rows} rows x {self.width} x "
                f"{self.height} texels, {'linear' if self.linear else 'per-corner'} blend, "
                f"{self.nbytes()} bytes]")
