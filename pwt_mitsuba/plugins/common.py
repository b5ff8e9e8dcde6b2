"""What the ``btf`` and ``pwt`` BSDFs share, written against the active variant.

* :func:`cosine_sample` / :func:`cosine_pdf` -- the one cosine-weighted
  hemisphere sampling routine both plugins use, so two renders with the same
  seed trace the same paths and their difference isolates the compression
  error;
* :func:`local_directions` -- view (``si.wi``) and light (``wo``) in the
  shading frame, mirrored to the upper hemisphere for two-sided materials,
  with the mask "both cosines positive";
* :class:`DirectionTables` -- :class:`~pwt_mitsuba.dirmap.DirectionMap` as
  gatherable arrays, and the per-lane barycentric weights of a direction;
* :class:`UVMap` -- ``to_uv`` / ``uv_scale`` handling;
* :func:`dyn_float` / :func:`dyn_uint` -- gatherable arrays in any variant;
* :func:`filter_type` / :func:`lookup_random` / :func:`choose` -- the
  ``filter_type`` parameter and stochastic filtering: the one hash of a lookup's
  inputs (so the ``btf`` and ``pwt`` BSDFs make the same choices for the same
  lookup) and the selection of one corner by its weight;
* :func:`sampling_options` / :class:`LightSampler` -- the ``sampling``
  parameter: ``cosine`` (cosine-weighted hemisphere) or ``btf``, directions
  drawn from the captured reflectance (:mod:`pwt_mitsuba.sampling`'s table,
  the three views' distributions mixed with their barycentric weights, plus a
  cosine-weighted fraction that keeps every direction reachable);
* :func:`measured_bsdf_base` -- the base class both BSDFs derive from: the
  common parameters (``filename``, ``scale``, ``two_sided``, ``uv_scale`` /
  ``to_uv``), flags, and ``eval`` / ``pdf`` / ``eval_pdf`` / ``sample`` /
  ``traverse`` written once over the subclass's ``_value(si, wo, active)``
  (linear sRGB), converted to the variant's ``Spectrum`` in one place,
  :func:`~pwt_mitsuba.plugins.spectrum.from_rgb`.

Everything here must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import math
import os
import struct
from array import array

import drjit as dr
import mitsuba as mi

from ..errors import BTFError
from .spectrum import from_rgb

__all__ = ["measured_bsdf_base", "resolve_filename", "side_sample", "cosine_sample", "cosine_pdf", "local_directions", "DirectionTables", "UVMap",
           "dyn_float", "dyn_uint", "gather_f", "gather_u", "light_paraboloid_clamped",
           "FILTER_TYPES", "filter_type", "LIGHT_NUMBER", "lookup_random", "hash_words", "choose",
           "SAMPLINGS", "DEFAULT_SAMPLING", "DEFAULT_COSINE_FRACTION", "sampling_options",
           "LightSampler"]

#: values of the ``filter_type`` parameter (both BSDFs)
FILTER_TYPES = ("bilinear", "stochastic")


def filter_type(props, plugin: str, path=None) -> str:
    """The ``filter_type`` parameter (default ``bilinear``); :class:`BTFError` otherwise."""
    val = str(props.get("filter_type", "bilinear")).strip().lower()
    if val not in FILTER_TYPES:
        raise BTFError(path, f"{plugin}: filter_type must be one of "
                             f"{', '.join(FILTER_TYPES)}, not {val!r}")
    return val


#: values of the ``sampling`` parameter (both BSDFs)
SAMPLINGS = ("cosine", "btf")
#: the ``sampling`` parameter's default
DEFAULT_SAMPLING = "btf"
#: the ``sampling_cosine`` parameter's default: the fraction of ``btf`` samples drawn
#: cosine-weighted
DEFAULT_COSINE_FRACTION = 0.1


def sampling_options(props, plugin: str, path=None) -> tuple:
    """``(sampling, sampling_cosine)`` from the properties; :class:`BTFError` otherwise."""
    val = str(props.get("sampling", DEFAULT_SAMPLING)).strip().lower()
    if val not in SAMPLINGS:
        raise BTFError(path, f"{plugin}: sampling must be one of {', '.join(SAMPLINGS)}, "
                             f"not {val!r}")
    frac = float(props.get("sampling_cosine", DEFAULT_COSINE_FRACTION))
    if not 0.0 < frac <= 1.0:
        raise BTFError(path, f"{plugin}: sampling_cosine must be in (0, 1], not {frac:g} "
                             f"(a positive fraction keeps every direction reachable)")
    return val, frac


# -- stochastic filtering: one hash of the lookup's inputs -------------------------
# xxHash32's primes; the mixing is xxHash32's short-input path (a round per 32-bit
# word, then its avalanche), evaluated in uint32 arithmetic in every variant
_P1, _P2, _P3, _P4, _P5 = 0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D, 0x27D4EB2F, 0x165667B1
_M32 = 0xFFFFFFFF


def _jit() -> bool:
    return dr.is_jit_v(mi.Float)


def _wrap(x):
    """uint32 wrap-around (JIT ``UInt32`` wraps by itself; scalar variants use ints)."""
    return x if _jit() else x & _M32


def _rotl(x, r: int):
    return _wrap(x << r) | (x >> (32 - r))


def _avalanche(h):
    h = h ^ (h >> 15)
    h = _wrap(h * _P2)
    h = h ^ (h >> 13)
    h = _wrap(h * _P3)
    return h ^ (h >> 16)


def _float_bits(x):
    """The IEEE bits of float32 values ``x`` (``UInt32`` per lane, or an int)."""
    if _jit():
        return dr.reinterpret_array(mi.UInt32, dr.detach(mi.Float(x)))
    return struct.unpack("<I", struct.pack("<f", float(x)))[0]


def hash_words(words, salt: int = 0):
    """xxHash32-style hash of 32-bit words (``UInt32`` per lane, or ints) with seed ``salt``."""
    h = (salt + _P5 + 4 * len(words)) & _M32
    for w in words:
        h = _wrap(h + _wrap(w * _P3))
        h = _wrap(_rotl(h, 17) * _P4)
    return _avalanche(h)


#: the index of :func:`lookup_random`'s number that also hashes ``wo`` (the light choice)
LIGHT_NUMBER = 1


def lookup_random(si, wo, count: int = 4, salt: int = 0):
    """``count`` uniform numbers in [0, 1) per lane, a hash of the lookup's inputs.

    The float bits of ``si.p``, ``si.wi`` and ``si.uv`` (as the BSDF receives them:
    local ``wi``, the mesh's uv) are hashed once (:func:`hash_words`), the *site*
    hash; number ``k`` is the avalanche of that hash plus ``(k + 1) * 0x9E3779B1``,
    its top 24 bits over 2^24.  Number :data:`LIGHT_NUMBER` (1, the light choice)
    hashes the site hash with the bits of ``wo`` instead.  So the view and texel
    choices (numbers 0, 2, 3, ...) depend on the site only: the lookups of one path
    vertex, which differ only in ``wo`` (the emitter sample's and the BSDF sample's),
    choose the same view and texel, and the second reads its texel record from
    cache (each lookup is still an unbiased estimate of the bilinear value; measured
    in the all-BTF scene at 256 x 256: ``bench/filtering.py``).  Both BSDFs call
    this one function, so for the same lookup the ground truth and a compressed
    file choose the same view, light and texel, and a difference of renders
    isolates the compression error.  ``si.p`` enters only the hash: lanes that
    differ only in ``si.p`` filter the same inputs with independent choices.
    """
    site = [_float_bits(c) for c in (si.p.x, si.p.y, si.p.z, si.wi.x, si.wi.y, si.wi.z,
                                       si.uv.x, si.uv.y)]
    h = hash_words(site, salt)
    out = []
    for k in range(count):
        base = h
        if k == LIGHT_NUMBER:
            base = hash_words([h] + [_float_bits(c) for c in (wo.x, wo.y, wo.z)], salt)
        r = _avalanche(_wrap(base + (((k + 1) * _P1) & _M32)))
        out.append(mi.Float(r >> 8) * (1.0 / (1 << 24)))
    return out


def choose(indices, weights, rnd):
    """One of ``indices`` picked with probability ``weights`` (non-negative, sum 1) by
    the uniform number ``rnd``; the chosen corner's estimate weighs 1 (weight /
    probability).

    ``rnd`` is scaled by the weights' sum, so rounding slack in the sum never
    selects a corner of zero weight.
    """
    cdfs, c = [], None
    for w in weights:
        c = w if c is None else c + w
        cdfs.append(c)
    r = rnd * cdfs[-1]
    chosen = indices[-1]
    for k in range(len(indices) - 2, -1, -1):
        if _jit():
            chosen = dr.select(r < cdfs[k], mi.UInt32(indices[k]), mi.UInt32(chosen))
        elif float(r) < float(cdfs[k]):
            chosen = indices[k]
    return chosen


def dyn_float(values):
    """A float32 table of ``values`` for :func:`gather_f` in the active variant."""
    if dr.is_jit_v(mi.Float):
        return mi.Float(values)
    return [float(x) for x in values]


def dyn_uint(values):
    """A uint32 table of ``values`` for :func:`gather_u` in the active variant."""
    if dr.is_jit_v(mi.Float):
        return mi.UInt32(values)
    return [int(x) for x in values]


def gather_f(table, index):
    """``table[index]`` per lane (JIT variants) or for one lane (scalar variants: a list or
    an ``array``)."""
    if isinstance(table, (list, array)):
        return table[int(index)]
    return dr.gather(mi.Float, table, index)


def gather_u(table, index):
    """Integer version of :func:`gather_f`."""
    if isinstance(table, list):
        return table[int(index)]
    return dr.gather(mi.UInt32, table, index)


def local_directions(si, wo, two_sided: bool, active=True):
    """Shading-frame view and light directions and the "both above" mask.

    For two-sided materials a view from below mirrors both directions to the
    upper hemisphere (so the back side shows the same BTF).
    """
    wi = mi.Vector3f(si.wi)
    wo = mi.Vector3f(wo)
    if two_sided:
        flip = mi.Frame3f.cos_theta(wi) < 0
        wi.z = dr.select(flip, -wi.z, wi.z)
        wo.z = dr.select(flip, -wo.z, wo.z)
    cos_i = mi.Frame3f.cos_theta(wi)
    cos_o = mi.Frame3f.cos_theta(wo)
    return wi, wo, active & (cos_i > 0) & (cos_o > 0)


def side_sample(si, two_sided: bool, active, draw):
    """A BSDF sample on the side of ``si.wi`` from ``draw(active) -> (wo, pdf)``, a
    direction in the upper hemisphere and its density (what both samplings provide).

    For two-sided materials a view from below mirrors the drawn direction to the lower
    hemisphere.  Returns ``(bs, active)``: a :class:`mitsuba.BSDFSample3f` with ``wo``,
    ``pdf``, ``eta``, ``sampled_type`` and ``sampled_component`` set, and the lanes where
    the sample is valid.
    """
    cos_i = mi.Frame3f.cos_theta(si.wi)
    active = active & ((cos_i != 0) if two_sided else (cos_i > 0))
    wo, pdf = draw(active)
    if two_sided:
        wo.z = dr.select(cos_i < 0, -wo.z, wo.z)
    bs = dr.zeros(mi.BSDFSample3f)
    bs.wo = wo
    bs.pdf = dr.select(active, pdf, 0.0)
    bs.eta = 1.0
    bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
    bs.sampled_component = mi.UInt32(0)
    return bs, active & (bs.pdf > 0)


def cosine_sample(si, sample2, two_sided: bool, active=True):
    """Cosine-weighted hemisphere sample on the side of ``si.wi`` (:func:`side_sample`)."""
    def draw(_):
        wo = mi.warp.square_to_cosine_hemisphere(sample2)
        return wo, mi.warp.square_to_cosine_hemisphere_pdf(wo)
    return side_sample(si, two_sided, active, draw)


def cosine_pdf(si, wo, two_sided: bool, active=True):
    """Density of :func:`cosine_sample` for direction ``wo``."""
    _, wo_l, ok = local_directions(si, wo, two_sided, active)
    return dr.select(ok, dr.maximum(wo_l.z, 0.0) * dr.inv_pi, 0.0)


class DirectionTables:
    """A :class:`~pwt_mitsuba.dirmap.DirectionMap` as arrays of the active variant.

    :meth:`weights` maps paraboloid coordinates (u, v) of a direction to the
    indices of three measured directions and their barycentric weights.
    Directions outside the measured range are first pulled radially onto the
    hull of the measured set (:meth:`clamp`), so the weights stay valid and
    vary continuously.

    Per triangle one record of 8 32-bit words (JIT variants: read with one
    packet gather): its first vertex and the linear map to the weights
    (:meth:`~pwt_mitsuba.dirmap.DirectionMap.barycentric_rows`, float32 bits),
    then the three direction indices (16 bits each).  A lookup is then two
    dependent reads (the map's triangle, its record) and no division but the
    renormalisation, instead of a triangle, three vertex indices and six
    coordinates (measured in the all-BTF scene, 256 x 256 ``pwt`` with
    ``filter_type`` stochastic, with the packed map below: 1.60 -> 1.44 x the
    time of ``diffuse`` + ``bitmap`` in one run).
    """

    #: 32-bit words per triangle record
    RECORD = 8

    def __init__(self, dmap):
        t = dmap.tables()
        self.n = len(dmap.dirs)
        self.degenerate = dmap.degenerate
        self.res = int(t["res"])
        self.n_angles = int(t["n_angles"])
        self.cx, self.cy = (float(c) for c in t["centroid"])
        verts = t["tri_vertices"]
        if self.n > 0xFFFF:       # records hold 16-bit indices (limits.MAX_DIRECTIONS: 4096)
            raise ValueError(f"{self.n} directions: at most 65535 fit a triangle record")
        self.i1 = int(verts[1])           # the degenerate sets' second direction
        self.hull = dyn_float(list(t["hull_radius"]) + [t["hull_radius"][0]])
        n_tri, rows = len(verts) // 3, t["barycentric_rows"]
        if not _jit():
            self.map_bits = 32
            self.map = dyn_uint(t["tri_of_texel"])
            self.records = [tuple(float(struct.unpack("<f", struct.pack("<f", x))[0])
                                  for x in rows[6 * k:6 * k + 6]) + tuple(verts[3 * k:3 * k + 3])
                            for k in range(n_tri)]
            return
        # JIT variants pack the map's triangle ids into 8 or 16 bits (4 or 2 per word):
        # a lookup reads it at random, and a map of 512 x 512 words (1 MB) does not stay
        # in cache beside a texel store
        self.map_bits = 8 if n_tri <= 256 else 16 if n_tri <= 65536 else 32
        per = 32 // self.map_bits
        ids = mi.UInt32(t["tri_of_texel"])
        n_words = (dr.width(ids) + per - 1) // per
        word = dr.arange(mi.UInt32, n_words)
        self.map = mi.UInt32(0)
        for j in range(per):
            k = word * per + j
            self.map |= dr.gather(mi.UInt32, ids, k, k < dr.width(ids)) << (self.map_bits * j)
        # records [triangle][RECORD]: the row's 6 float32 bits, i0 | i1 << 16, i2
        bits = dr.reinterpret_array(mi.UInt32, mi.Float(rows))
        tv = mi.UInt32(verts)
        idx = dr.arange(mi.UInt32, n_tri * self.RECORD)
        tri, j = idx // self.RECORD, idx % self.RECORD
        self.records = dr.select(
            j < 6, dr.gather(mi.UInt32, bits, 6 * tri + dr.minimum(j, 5), j < 6),
            dr.select(j == 6, dr.gather(mi.UInt32, tv, 3 * tri) |
                      (dr.gather(mi.UInt32, tv, 3 * tri + 1) << 16),
                      dr.gather(mi.UInt32, tv, 3 * tri + 2)))
        dr.eval(self.map, self.records)

    def clamp(self, u, v):
        """Pull (u, v) radially onto the measured hull when outside it.

        Returns ``(u', v', outside)``.
        """
        du, dv = u - self.cx, v - self.cy
        r = dr.sqrt(du * du + dv * dv)
        ang = dr.atan2(dv, du)
        ang = dr.select(ang < 0, ang + 2 * math.pi, ang)
        s = ang * (self.n_angles / (2 * math.pi))
        k = mi.UInt32(dr.clip(mi.Int32(dr.floor(s)), 0, self.n_angles - 1))
        f = dr.clip(s - mi.Float(k), 0.0, 1.0)
        rh = dr.lerp(gather_f(self.hull, k), gather_f(self.hull, k + 1), f)
        rh = rh * (1.0 - 1e-5)
        outside = r > rh
        sc = dr.select(outside, rh / dr.maximum(r, 1e-12), 1.0)
        return self.cx + du * sc, self.cy + dv * sc, outside

    def _triangle(self, texel):
        """The map's triangle id at ``texel`` (unpacked from 8 or 16 bits on JIT variants)."""
        if self.map_bits == 32:
            return gather_u(self.map, texel)
        shift = 2 if self.map_bits == 8 else 1
        word = dr.gather(mi.UInt32, self.map, texel >> shift)
        return (word >> ((texel & ((1 << shift) - 1)) * self.map_bits)) & ((1 << self.map_bits) - 1)

    def _record(self, t):
        """The triangle's record: ``(ax, ay, a1, b1, a2, b2), (i0, i1, i2)``."""
        if isinstance(self.records, list):
            rec = self.records[int(t)]
            return rec[:6], rec[6:]
        w = dr.gather(mi.ArrayXu, self.records, t, shape=(self.RECORD, dr.width(t)))
        f = tuple(dr.reinterpret_array(mi.Float, w[k]) for k in range(6))
        return f, (w[6] & 0xFFFF, w[6] >> 16, w[7])

    def weights(self, u, v, clamped: bool = False):
        """Indices ``(i0, i1, i2)`` and weights ``(w0, w1, w2)`` (sum 1, >= 0).

        ``clamped``: (u, v) already went through :meth:`clamp` (e.g. from
        :func:`light_paraboloid_clamped`), so it is not clamped again.
        """
        if self.degenerate:
            z, i1 = mi.UInt32(0), mi.UInt32(self.i1)
            return (z, i1, i1), (mi.Float(0.5), mi.Float(0.5) if self.n > 1 else mi.Float(0.0),
                                 mi.Float(0.0) if self.n > 1 else mi.Float(0.5))
        if not clamped:
            u, v, _ = self.clamp(u, v)
        r = self.res
        ix = mi.UInt32(dr.clip(mi.Int32(dr.floor((u + 1.0) * 0.5 * r)), 0, r - 1))
        iy = mi.UInt32(dr.clip(mi.Int32(dr.floor((v + 1.0) * 0.5 * r)), 0, r - 1))
        (ax, ay, a1, b1, a2, b2), idx = self._record(self._triangle(iy * r + ix))
        du, dv = u - ax, v - ay
        w1 = dr.fma(a1, du, b1 * dv)
        w2 = dr.fma(a2, du, b2 * dv)
        w0 = 1.0 - w1 - w2
        w0, w1, w2 = dr.maximum(w0, 0.0), dr.maximum(w1, 0.0), dr.maximum(w2, 0.0)
        inv = 1.0 / dr.maximum(w0 + w1 + w2, 1e-12)
        return idx, (w0 * inv, w1 * inv, w2 * inv)


def light_paraboloid_clamped(tables: DirectionTables, wo, cosine_included: bool):
    """Paraboloid coordinates of light ``wo`` pulled into the measured range.

    Returns ``(u, v, factor)``: when the light lies beyond the measured range
    its direction is clamped onto the hull, and ``factor`` =
    cos(theta_light) / cos(theta_clamped) (for data that includes the cosine)
    makes the value fall continuously to zero at the horizon.
    """
    z = dr.maximum(wo.z, 0.0)
    d = 1.0 + z
    u, v = wo.x / d, wo.y / d
    uc, vc, outside = tables.clamp(u, v)
    factor = mi.Float(1.0)
    if cosine_included:
        r2 = uc * uc + vc * vc
        zc = (1.0 - r2) / (1.0 + r2)
        factor = dr.select(outside, z / dr.maximum(zc, 1e-6), 1.0)
    return uc, vc, factor


class LightSampler:
    """``sampling="btf"``: light directions drawn from a :class:`~pwt_mitsuba.sampling.SamplingTable`.

    Per view a piecewise-constant density q over the unit square's cells
    (:meth:`~pwt_mitsuba.sampling.SamplingTable.distribution`), mapped onto the
    hemisphere by ``square_to_cosine_hemisphere`` (q cos(theta) / pi per
    steradian; a Lambertian BTF has a constant q).  A lookup at view corners
    ``(v_k, a_k)`` samples

        p(wo) = cos(theta_o) / pi (c + (1 - c) sum_k a_k q_{v_k}(wo)),

    ``c`` = ``sampling_cosine``: ``sample1 < c`` draws the cosine-weighted
    direction; otherwise ``sample1`` rescaled picks a view by its weight, and
    ``sample2`` picks that view's row (t) and cell (s) by binary searches of the
    cumulative tables (``log2(res)`` steps each) and a uniform point in the cell.
    :meth:`pdf` is that mixture's exact density (three table reads).  Both BSDFs
    build it from the same table with this code, so for the same lookup they
    sample the same directions.
    """

    def __init__(self, table, light_map, cosine_included: bool, cosine_fraction: float):
        from .. import compute as C
        d = table.distribution(light_map, cosine_included)
        self.res = int(d["res"])
        if self.res & (self.res - 1):
            raise ValueError(f"the sampling grid's side {self.res} must be a power of 2")
        self.steps = [1 << k for k in range(self.res.bit_length() - 2, -1, -1)]
        # the compute backend's arrays become the variant's (for scalar variants compact
        # host arrays of float32, indexed like the lists gather_f reads)
        self.pdf_t, self.rows, self.cols = (
            mi.Float(C.to_numpy(d[k])) if _jit() else array("f", C.to_numpy(d[k]).tobytes())
            for k in ("pdf", "rows", "cols"))
        self.c = float(cosine_fraction)

    def _cell(self, st):
        r = self.res
        i = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.x * r)), 0, r - 1))
        j = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.y * r)), 0, r - 1))
        return j * r + i

    def pdf(self, views, wo, active=True):
        """Density of :meth:`sample` at local ``wo`` (upper hemisphere) for view corners
        ``views`` = ``((i0, i1, i2), (a0, a1, a2))``."""
        (v0, v1, v2), (a0, a1, a2) = views
        cell = self._cell(mi.warp.cosine_hemisphere_to_square(wo))
        g = self.res * self.res
        mix = (a0 * gather_f(self.pdf_t, v0 * g + cell) + a1 * gather_f(self.pdf_t, v1 * g + cell)
               + a2 * gather_f(self.pdf_t, v2 * g + cell))
        cos = dr.maximum(wo.z, 0.0) * dr.inv_pi
        return dr.select(active & (wo.z > 0), cos * (self.c + (1.0 - self.c) * mix), 0.0)

    def _search(self, table, base, u):
        """Index ``k`` in ``[0, res)`` with ``table[base + k - 1] <= u < table[base + k]``
        (a cumulative distribution ending at 1), and ``u`` rescaled into that entry."""
        lo = mi.UInt32(0) if _jit() else 0
        for step in self.steps:
            below = gather_f(table, base + lo + (step - 1)) <= u
            lo = dr.select(below, lo + step, lo)
        k = dr.minimum(lo, self.res - 1)
        hi = gather_f(table, base + k)
        prev = dr.select(k > 0, gather_f(table, base + dr.maximum(k, 1) - 1), 0.0)
        f = dr.clip((u - prev) / dr.maximum(hi - prev, 1e-30), 0.0, 0.99999994)
        return k, f

    def sample(self, views, sample1, sample2, active=True):
        """A local direction in the upper hemisphere and its density :meth:`pdf`."""
        (v0, v1, v2), (a0, a1, a2) = views
        use_cos = sample1 < self.c
        s = dr.clip((sample1 - self.c) / (1.0 - self.c), 0.0, 1.0) if self.c < 1.0 else sample1
        view = choose((v0, v1, v2), (a0, a1, a2), s)
        r = self.res
        j, fy = self._search(self.rows, view * r, sample2.y)
        i, fx = self._search(self.cols, (view * r + j) * r, sample2.x)
        st = mi.Point2f((mi.Float(i) + fx) * (1.0 / r), (mi.Float(j) + fy) * (1.0 / r))
        wo = mi.warp.square_to_cosine_hemisphere(dr.select(use_cos, sample2, st))
        return wo, self.pdf(views, wo, active)


class UVMap:
    """Texture-coordinate transform from ``to_uv`` (a transform) or ``uv_scale``.

    ``uv_scale`` takes one number or "su, sv"; ``to_uv`` an affine transform
    as for Mitsuba's ``bitmap`` texture.  Both may not be given together.
    """

    def __init__(self, props, plugin: str):
        has_t = "to_uv" in props
        has_s = "uv_scale" in props
        if has_t and has_s:
            raise BTFError(None, f"{plugin}: give either 'to_uv' or 'uv_scale', not both")
        self.su, self.sv, self.ou, self.ov = 1.0, 1.0, 0.0, 0.0
        self.m = None
        if has_s:
            val = props.get("uv_scale")
            if isinstance(val, str):
                parts = [p for p in val.replace(",", " ").split() if p]
                try:
                    nums = [float(p) for p in parts]
                except ValueError:
                    raise BTFError(None, f"{plugin}: uv_scale {val!r} is not a number") from None
            else:
                nums = [float(val)]
            if len(nums) == 1:
                nums = nums * 2
            if len(nums) != 2 or not all(math.isfinite(x) and x != 0 for x in nums):
                raise BTFError(None, f"{plugin}: uv_scale must be one or two non-zero numbers")
            self.su, self.sv = nums
        if has_t:
            t = props.get("to_uv")
            M = t.matrix
            # 3x3 (ScalarTransform3f) or 4x4 (ScalarTransform4f): take the 2-D affine part
            n = 3 if dr.shape(M)[0] == 3 else 4
            last = n - 1
            self.m = ((float(M[0][0]), float(M[0][1]), float(M[0][last])),
                      (float(M[1][0]), float(M[1][1]), float(M[1][last])))

    def __call__(self, uv):
        if self.m is not None:
            (a, b, c), (d, e, f) = self.m
            return mi.Point2f(a * uv.x + b * uv.y + c, d * uv.x + e * uv.y + f)
        return mi.Point2f(uv.x * self.su + self.ou, uv.y * self.sv + self.ov)

    def __repr__(self):
        if self.m is not None:
            return f"to_uv={self.m}"
        return f"uv_scale=({self.su:g}, {self.sv:g})"


def resolve_filename(props, plugin: str) -> str:
    if "filename" not in props:
        raise BTFError(None, f"{plugin}: the 'filename' parameter is required")
    name = str(props.get("filename"))
    fr = mi.file_resolver()
    path = str(fr.resolve(name))
    if not os.path.exists(path):
        raise BTFError(path, f"{plugin}: file not found")
    return path


_BASES = {}


def measured_bsdf_base():
    """The shared base class of the ``btf`` and ``pwt`` BSDFs for the active variant.

    Subclasses call ``_init_common(props, plugin)`` first, implement
    ``_value(si, wo, active) -> (value, valid)`` (the BTF value, cosine
    included) and finish with ``_set_flags()``.  (nanobind classes take one
    base only, so this is a per-variant base class rather than a mixin.)
    """
    variant = mi.variant()
    base = _BASES.get(variant)
    if base is not None:
        return base

    class MeasuredBSDF(mi.BSDF):
        def _init_common(self, props, plugin: str):
            self.filename = resolve_filename(props, plugin)
            self.scale = mi.Float(float(props.get("scale", 1.0)))
            dr.make_opaque(self.scale)
            self.two_sided = bool(props.get("two_sided", False))
            self.uvmap = UVMap(props, plugin)

        def _init_sampling(self, props, plugin: str):
            """The ``sampling`` / ``sampling_cosine`` parameters (before ``_load``)."""
            self.sampling, self.sampling_cosine = sampling_options(props, plugin, self.filename)
            self.sampler = None

        def _make_sampler(self, table, light_map):
            """``sampling="btf"``: the sampler of ``table`` (a SamplingTable)."""
            if self.sampling == "btf":
                self.sampler_table = table
                self.sampler = LightSampler(table, light_map, self.cosine_included,
                                            self.sampling_cosine)

        def _set_flags(self):
            flags = (mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
                     | mi.BSDFFlags.SpatiallyVarying)
            if self.two_sided:
                flags = flags | mi.BSDFFlags.BackSide
            self.m_flags = flags
            self.m_components = [flags]

        def _view_corners(self, wi):
            """Barycentric view corners of the local view ``wi`` (upper hemisphere)."""
            d = 1.0 + dr.maximum(wi.z, 0.0)
            return self.views.weights(wi.x / d, wi.y / d)

        # _value works in linear sRGB (mi.Color3f); from_rgb turns the result into
        # the variant's Spectrum (RGB, luminance, upsampled spectrum, depolarizer)
        def eval(self, ctx, si, wo, active=True):
            value, _ = self._value(si, wo, active)
            return from_rgb(value, si)

        def eval_pdf(self, ctx, si, wo, active=True):
            if self.sampler is None:
                value, _ = self._value(si, wo, active)
                return from_rgb(value, si), cosine_pdf(si, wo, self.two_sided, active)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            corners = self._view_corners(wi)              # shared by value and density
            value, _ = self._value(si, wo, active, corners)
            return from_rgb(value, si), dr.select(ok, self.sampler.pdf(corners, wo_l, ok), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            if self.sampler is None:
                return cosine_pdf(si, wo, self.two_sided, active)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            return dr.select(ok, self.sampler.pdf(self._view_corners(wi), wo_l, ok), 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            corners = None
            if self.sampler is None:
                bs, ok = cosine_sample(si, sample2, self.two_sided, active)
            else:
                bs, ok, corners = self._sample_btf(si, sample1, sample2, active)
            value, ok2 = self._value(si, bs.wo, ok, corners)
            weight = dr.select(ok2, value / dr.maximum(bs.pdf, 1e-12), mi.Color3f(0.0))
            return bs, from_rgb(weight, si)

        def _sample_btf(self, si, sample1, sample2, active):
            """``sampling="btf"``: a direction from the LightSampler on the side of ``si.wi``
            (:func:`side_sample`); returns ``(bs, active, view corners)``."""
            wi = mi.Vector3f(si.wi)
            wi.z = dr.abs(wi.z)       # as local_directions mirrors it (else: inactive lanes)
            corners = self._view_corners(wi)
            bs, ok = side_sample(si, self.two_sided, active,
                                 lambda act: self.sampler.sample(corners, sample1, sample2, act))
            return bs, ok, corners

        def eval_diffuse_reflectance(self, si, active=True):
            # the value at normal light (cos = 1) times pi: an albedo-like colour
            value, _ = self._value(si, mi.Vector3f(0.0, 0.0, 1.0), active)
            return from_rgb(value * dr.pi, si)

        def traverse(self, callback):
            callback.put("scale", self.scale, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys):
            dr.make_opaque(self.scale)

    _BASES[variant] = MeasuredBSDF
    return MeasuredBSDF
