"""The ``pwt`` BSDF: renders a compressed BTF (``.pwt``: PWT, PTM or per-view PCA).

.. _bsdf-pwt:

Polynomial Wavelet Tree BTF (:monosp:`pwt`)
-------------------------------------------

.. pluginparameters::

 * - filename
   - |string|
   - A ``.pwt`` file written by ``pwt-encode`` (kind ``pwt``, ``ptm-rgb``,
     ``ptm-lrgb`` or ``pca``). (Default: none, required)
 * - scale
   - |float|
   - Multiplier of every value. (Default: 1.0)
   - |exposed|, |differentiable|
 * - uv_scale
   - |string|
   - One number or "su, sv": texture repeats per unit of the mesh's uv. (Default: 1)
 * - to_uv
   - |transform|
   - Affine uv transform, instead of ``uv_scale``. (Default: identity)
 * - two_sided
   - |bool|
   - Show the BTF on both sides of the surface. (Default: false)
 * - filter_type
   - |string|
   - ``bilinear`` or ``stochastic``: how the 3 views, the 4 texels and the
     tabulated light functions' 3 lights are combined (below).  With
     ``stochastic`` a single ``eval`` is an unbiased estimate of the
     ``bilinear`` value; ask for ``bilinear`` for exact, deterministic values
     (decoder comparisons, gradients, checks against ``pwt-eval``).
     (Default: stochastic)
 * - sampling
   - |string|
   - ``btf`` or ``cosine``: how ``sample`` draws light directions -- from the
     captured reflectance (below), or cosine-weighted. (Default: btf)
 * - sampling_cosine
   - |float|
   - With ``sampling`` ``btf``: the fraction of samples drawn cosine-weighted, in
     (0, 1] (a defensive share that keeps every direction reachable). (Default: 0.1)
 * - store
   - |string|
   - ``auto``, ``principal`` or ``coefficients``: what the plugin holds to render
     (below).  ``auto``: ``principal`` for the kinds whose value is linear in
     their planes (``pwt``, ``ptm-rgb``, ``pca``), ``coefficients`` for
     ``ptm-lrgb``.  (Default: auto)
 * - rank
   - |int|
   - ``store`` ``principal``: principal planes per view, 4, 8, 12 or 16; 0: the
     rank ``pwt-encode`` chose for the file (its header's ``render`` field; 8
     for files without one).  (Default: 0)
 * - mipmap
   - |bool|
   - Select a mip level from the ray footprint (``si.duv_dx``, ``si.duv_dy``)
     when the integrator provides it. (Default: true)
 * - mip_bias
   - |float|
   - Added to the mip level (log2 of the footprint in texels); without a
     footprint it is the level itself. (Default: 0.0)
 * - mip_levels
   - |int|
   - Mip levels to store (1: full resolution only).  0 (auto): all of them
     (down to a side of 1 texel or an odd size) when that store stays within
     3 GiB, else the most that do, at least 1, with a warning naming the
     value that stores them all; lookups clamp to the stored levels.
     (Default: 0)

At load the plugin decodes every view's coefficient planes -- for ``pwt``
files the inverse wavelet transform is precomputed on the polynomial
coefficients -- a chunk of views at a time (a first pass over the quantised
bands finds the planes any view uses), and keeps, with a mip pyramid whose coarse
levels are partial reconstructions of the wavelet tree:

* ``store`` ``principal`` (the default): per view, the ``rank`` principal planes
  of the view's values at the measured lights -- the best rank-``k`` factorisation
  ``U P`` of those values, solved from the planes' Gram matrix
  (:mod:`pwt_mitsuba.principal`) -- as 8-bit planes, all planes of a texel in
  ``k / 4`` 32-bit words (:mod:`pwt_mitsuba.plugins.bytestore`), and per view and
  measured light a half-float row of ``3 (k + 1)`` values (``U`` scaled by each
  plane's range, and a bias).  ``k`` bytes per texel and mip texel instead of two
  per coefficient plane: a 400 x 400 x 151 x 151 file at rank 8 holds 10.7 B per
  texel and view, below PTM-RGB's 18 (``pwt-encode --render-budget``; ``pwt-info``
  shows it).  The light dependence is then the measured lights' table rows blended
  barycentrically, as the ``btf`` ground truth blends its measured images;
* ``store`` ``coefficients``: every coefficient plane any view uses, as half
  floats (:mod:`pwt_mitsuba.plugins.texelstore`: all planes of a texel side by
  side, two per 32-bit word, read with packet gathers), with the kind's light
  basis evaluated per lookup (the polynomials at the light direction): the file's
  exact values between the measured lights too, at 2 bytes per plane (up to ~200
  B per texel and view); ``pwt-encode --max-planes`` bounds the planes, which is
  what a lookup costs.

A lookup:

* the view direction ``si.wi`` goes through a precomputed paraboloid map of
  the Delaunay triangulation of the measured views to 3 views and their
  barycentric weights;
* the light direction ``wo`` goes through the paraboloid map into the
  polynomials (PTM: the light's (x, y)); tabulated light functions (a PWT
  subband's principal light functions, a per-view PCA's weights) are
  interpolated barycentrically over the Delaunay triangulation of the measured
  lights (one triangle lookup per lane, shared by the 3 views); lights beyond
  the measured range are clamped onto it and scaled by the cosine ratio, so
  values stay finite, non-negative and continuous down to the horizon;
* (``principal``) per view, the table rows of the 3 light corners are blended and
  the 4 texels of a bilinear (periodic) footprint's planes are blended, then
  dotted; (``coefficients``) per view, the 4 texels of the footprint are read,
  each texel's planes dotted with the light basis as they arrive; at the mip level
  nearest to log2(footprint in texels) + ``mip_bias``.  Mitsuba
  3.9's ``path`` integrator passes no uv footprint to BSDFs, so there the
  level is ``mip_bias`` alone (0: full resolution).

``filter_type`` ``stochastic`` (stochastic texture filtering, Pharr, Wronski,
Salvi and Fajardo 2024) replaces each blend by one corner chosen with its
weight: one view by its barycentric weight, one texel by its bilinear weights
and, for tabulated light functions and the principal table, one light by its
barycentric weight, so a
lookup reads 1 texel record instead of 12 (and 1 row of tabulated functions
instead of 9).  The value is linear in the planes and in the tabulated
functions, so the expectation over the choices is the bilinear value; for
``ptm-lrgb`` (luminance polynomial times RGB at a texel) the two factors read
independently chosen texels, so the expectation of the product is again the
product of the bilinear values.  The random numbers are the hash of the
lookup's inputs that the ``btf`` BSDF uses
(:func:`~pwt_mitsuba.plugins.choice.lookup_random`: the float bits of
``si.p``, ``si.wi`` and ``si.uv``, and for the light choice ``wo`` too), so a
``pwt`` render and the ground truth make the same choices and their difference
isolates the compression error.  The view and texel choices leave ``wo`` out,
so a path vertex's two lookups (emitter sample, BSDF sample) read the same
texel record, the second from cache.  Each estimate is clamped at 0 (see
``docs/plugins.md``).

``eval`` returns the BTF value (cosine included); ``sample`` / ``pdf`` use the
routines shared with the ``btf`` BSDF (cosine-weighted, or ``sampling`` ``btf``).

``sampling`` ``btf`` draws light directions from the captured reflectance, as the
``btf`` BSDF does and with the same code (:mod:`pwt_mitsuba.sampling`,
:class:`~pwt_mitsuba.plugins.lightsampler.LightSampler`), from the table ``pwt-encode``
computed from the raw input and stored in the ``.pwt`` (every kind): the compressed
file and its ground truth sample the same directions for the same lookup.  A
``.pwt`` written without a table gets one from its decoded views, with a warning.

.. tabs::

    .. code-tab:: xml

        <bsdf type="pwt">
            <string name="filename" value="corduroy.pwt"/>
            <string name="uv_scale" value="4"/>
        </bsdf>

    .. code-tab:: python

        'type': 'pwt',
        'filename': 'corduroy.pwt',
        'uv_scale': '4'
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .. import principal as PR
from ..dirmap import DirectionMap
from ..errors import BTFError
from ..limits import check_store, format_bytes
from ..planes import plane_layout, tabulated_functions, view_planes
from ..progress import Progress
from ..pwtfile import open_pwt
from ..sampling import light_table
from .base import measured_bsdf_base
from .choice import choose, lookup_random
from .dirtables import DirectionTables, light_paraboloid_clamped
from .frames import local_directions
from .mipmaps import max_levels, mip_chain
from .packets import WordParts
from .principalstore import build as build_principal
from .principalstore import passes
from .principalstore import working_bytes
from .texelstore import HalfRows, TexelStore

__all__ = ["make_class"]


#: values of the ``store`` parameter
STORES = ("auto", "principal", "coefficients")

#: ``mip_levels`` = 0 (auto) stores all mip levels while the store stays within this
MIP_AUTO_BYTES = 3 << 30

#: loads of more half floats than this (about 10 s) show a progress line
PROGRESS_HALVES = 1 << 27


def make_class():
    """Build the ``pwt`` BSDF class for the active variant."""

    class PWTBSDF(measured_bsdf_base()):
        __doc__ = __doc__

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self._init_common(props, "pwt")
            self.mipmap = bool(props.get("mipmap", True))
            self.mip_bias = float(props.get("mip_bias", 0.0))
            self.mip_levels = int(props.get("mip_levels", 0))
            if self.mip_levels < 0:
                raise BTFError(self.filename, f"mip_levels {self.mip_levels} must be >= 0 "
                                              "(0: auto)")
            self.store_option = str(props.get("store", "auto")).strip().lower()
            if self.store_option not in STORES:
                raise BTFError(self.filename, f"pwt: store must be one of "
                                              f"{', '.join(STORES)}, not "
                                              f"{self.store_option!r}")
            self.rank_option = int(props.get("rank", 0))
            if self.rank_option and self.rank_option not in PR.RANKS:
                raise BTFError(self.filename, f"pwt: rank must be 0 (the file's) or one of "
                                              f"{', '.join(map(str, PR.RANKS))}, not "
                                              f"{self.rank_option}")
            with open_pwt(self.filename) as f:
                try:
                    self._load(f)
                except ValueError as e:          # the texel store's checks
                    raise BTFError(self.filename, f"cannot build the render data: {e}") from None
            self._set_flags()

        # -- loading -----------------------------------------------------------------
        def _load(self, f):
            n_planes = self._read_header(f)
            if self.store_kind == "principal":
                # no first pass: the store tabulates every light function itself, and a
                # plane zero in every view adds zero rows to the solve
                self.K, self.table = 0, None
                self.plane_ids = list(range(n_planes))
                self._store_principal(f, n_planes)
            else:
                self._scan_views(f, n_planes)
                self._store_views(f, n_planes)

        def _read_header(self, f) -> int:
            """What the header gives: sizes, mip levels, direction tables, the sampler;
            checks the smallest store fits.  Returns the number of planes a view decodes."""
            self.kind = f.kind.name
            # everything kind-specific (the planes, the light basis at a lookup, how the
            # views combine) is asked of the kind: pwt_mitsuba.kinds
            self.spec = f.kind
            self.name = f.name
            self.w, self.h = f.width, f.height
            self.n_views, self.n_lights = f.n_views, f.n_lights
            self.cosine_included = f.cosine_included
            self.file_bytes = f.bytes_on_disk
            lay = plane_layout(f)
            self.n_basis, self.n_colour = lay["n_basis"], lay["n_colour"]
            n_planes = lay["n_planes"]
            self.levels = max_levels(self.h, self.w) if self.mipmap else 1
            if self.mip_levels:
                self.levels = min(self.levels, self.mip_levels)
            # the smallest store (one plane) and one view's decoded planes, from the
            # header alone, before anything is allocated
            self._check_memory(1, n_planes, 1)
            self.views = DirectionTables(DirectionMap(f.view_dirs, path=self.filename))
            light_map = DirectionMap(f.light_dirs, path=self.filename)
            self.lights = DirectionTables(light_map)
            self.spec.check_render(self.filename)
            if self.sampling == "btf":
                self._make_sampler(self._sampling_table(f), light_map)
            self.wavelet = self.spec.render_wavelet
            linear = PR.is_linear(self.spec)
            if self.store_option == "principal" and not linear:
                raise BTFError(self.filename, f"pwt: store \"principal\" needs a kind whose "
                                              f"value is linear in its planes; {self.kind} "
                                              f"renders from its coefficients (store "
                                              f"\"auto\" or \"coefficients\")")
            self.store_kind = ("coefficients" if self.store_option == "coefficients"
                               or not linear else "principal")
            self.rank = self.rank_option or f.render_rank
            self.file_rank = f.render_rank if f.render is not None else None
            return n_planes

        def _scan_views(self, f, n_planes: int, table: bool = True):
            """Pass 1 (no planes kept): the tabulated light functions (pca eigen-image
            weights, pwt principal functions; their half-float table unless ``table`` is
            false) and the planes non-zero in some view (``plane_ids``)."""
            self.K = 0
            w = []
            used = [False] * n_planes
            for i in range(self.n_views):
                self.K, wi = tabulated_functions(f, i)
                if wi and not C.all_finite(C.tensor(wi, (len(wi),))):
                    raise BTFError(self.filename, f"view {i}: the tabulated light functions "
                                                  "have non-finite (NaN/Inf) values")
                if table:
                    w.extend(wi)
                for k in self.spec.nonzero_planes(i):
                    used[k] = True
            if not table:
                self.K = 0          # the principal store tabulates every function itself
            # [view * n_lights + light][K], half floats like the planes
            self.table = (HalfRows(C.Float(w), self.n_views * self.n_lights, self.K)
                          if self.K else None)
            for k in self.spec.always_stored:
                used[k] = True
            self.plane_ids = [k for k in range(n_planes) if used[k]]
            if not self.plane_ids:
                self.plane_ids = [0]

        def _store_views(self, f, n_planes: int):
            """Pass 2: the mip levels and memory check for the stored planes, then the
            texel store, one view at a time (:meth:`_view_chains`)."""
            p = len(self.plane_ids)
            if self.mip_levels == 0 and self.levels > 1:
                self._auto_levels(p)
            self._check_memory(p, n_planes, self.levels)
            dr.flush_malloc_cache()             # pass 1's temporaries, before the store
            halves = self.n_views * TexelStore.layout(1, p, self.h, self.w, self.levels)[5] * p
            bar = Progress(self.n_views, f"pwt: {self.name}: views",
                           enabled=halves > PROGRESS_HALVES)
            # all planes of a texel side by side, read as packets: see texelstore
            self.store = TexelStore.from_chains(self._view_chains(f, n_planes), self.h, self.w,
                                                self.levels, n_tiles=self.n_views, planes=p,
                                                progress=bar)
            self.channels = self.store.channels

        def _store_principal(self, f, n_planes: int):
            """Pass 2 of the principal store: the mip levels and memory check, then the
            rank-``k`` planes and table, a chunk of views at a time (:mod:`principalstore`)."""
            p = len(self.plane_ids)
            full = self.levels
            if self.mip_levels == 0:
                while self.levels > 1 and self._principal_bytes(self.levels) > MIP_AUTO_BYTES:
                    self.levels -= 1
                if self.levels < full:
                    mi.Log(mi.LogLevel.Warn,
                           f"pwt: {self.filename}: storing {self.levels} of {full} mip levels "
                           f"({format_bytes(self._principal_bytes(self.levels))}): set "
                           f"mip_levels = {full} to store them")
            nbytes = self._principal_bytes(self.levels) + working_bytes(
                p, self.h, self.w, self.n_lights, self.n_views)
            hw = self.h * self.w
            check_store(self.filename, nbytes,
                        [self.n_views * TexelStore.layout(1, 1, self.h, self.w,
                                                          self.levels)[4] * self.rank // 4,
                         PR.CHUNK_BYTES // 4 + p * hw, hw * n_planes],
                        what=f"render data ({self.n_views} views of {self.w} x {self.h} "
                             f"texels, {self.rank} principal planes of {p}, "
                             f"{self.levels} mip levels)")
            dr.flush_malloc_cache()
            rotation = self._rotation(f, p, n_planes)
            # every pass of the build (principalstore.build: the solve's, then the
            # planes'; one with the file's rotation)
            n = passes(rotation)
            bar = Progress(n * self.n_views,
                           f"pwt: {self.name}: views" + (f" x {n} passes" if n > 1 else ""),
                           enabled=self.n_views * hw * p > PROGRESS_HALVES)
            self.principal = build_principal(f, self.plane_ids, self.rank, self.levels,
                                             self.wavelet, progress=bar, path=self.filename,
                                             rotation=rotation)
            self.plane_ids = self.principal.planes_used
            self.channels = self.rank

        def _rotation(self, f, p: int, n_planes: int):
            """The file's principal subspace (its ``render`` field's rotation over every
            plane), when it serves the store's rank and its ``p`` planes are all
            ``n_planes``; else ``None`` (solved at load)."""
            if f.render_rotation is None or self.rank > f.render_rank or p != n_planes:
                return None
            return f.render_rotation

        def _principal_bytes(self, levels: int) -> int:
            return PR.store_bytes(self.rank, self.n_views, self.n_lights, self.h, self.w,
                                  levels)

        def _view_chains(self, f, n_planes: int):
            """Pass 2's views: one view's stored planes and mip pyramid at a time."""
            p, hw = len(self.plane_ids), self.h * self.w
            keep = C.UInt32(self.plane_ids)
            for i in range(self.n_views):
                t = view_planes(f, i)
                if not C.all_finite(t):
                    raise BTFError(self.filename, f"view {i}: the coefficient planes have "
                                                  "non-finite (NaN/Inf) values")
                if p == n_planes:                   # every plane kept: no copy
                    sel = t.array
                else:
                    idx = dr.arange(C.UInt32, p * hw)
                    sel = dr.gather(C.Float, t.array,
                                    dr.gather(C.UInt32, keep, idx // hw) * hw + idx % hw)
                del t
                yield mip_chain(C.TensorXf(sel, shape=(p, self.h, self.w)), self.levels,
                                self.wavelet)

        def _sampling_table(self, f):
            """The file's sampling table (the encoder's, from the raw data); files
            written without one get it from their own decoded views, with a warning
            (the ground truth then samples slightly different directions)."""
            table = f.sampling_table()
            if table is None:
                mi.Log(mi.LogLevel.Warn,
                       f"pwt: {self.filename}: the file has no sampling table (written by an "
                       f"older pwt-encode, or left out of a size budget it would have taken "
                       f"more than 1 % of); computing it from the decoded views, so the btf "
                       f"BSDF of its source samples slightly different directions")
                table = light_table(f, progress=False)
            return table

        def _store_bytes(self, planes: int, levels: int) -> int:
            """Bytes of a store of ``planes`` planes and ``levels`` mip levels (JIT layout)."""
            _, _, _, _, _, texels = TexelStore.layout(self.n_views, planes, self.h, self.w,
                                                      levels)
            words = sum(part.width for part in WordParts.plan((planes + 1) // 2))
            return texels * words * 4

        def _auto_levels(self, planes: int):
            """``mip_levels`` = 0: the most levels (at least 1) within MIP_AUTO_BYTES."""
            full = self.levels
            while self.levels > 1 and self._store_bytes(planes, self.levels) > MIP_AUTO_BYTES:
                self.levels -= 1
            if self.levels < full:
                mi.Log(mi.LogLevel.Warn,
                       f"pwt: {self.filename}: storing {self.levels} of {full} mip levels "
                       f"({format_bytes(self._store_bytes(planes, self.levels))}; all "
                       f"{full} would need "
                       f"{format_bytes(self._store_bytes(planes, full))}): set mip_levels "
                       f"= {full} to store them; coarser lookups use level {self.levels - 1}")

        def _check_memory(self, planes: int, n_planes: int, levels: int):
            """Refuse a store of ``planes`` planes and ``levels`` mip levels (and the
            decode of one view's ``n_planes`` planes) that cannot be allocated (see
            :mod:`pwt_mitsuba.limits`)."""
            _, _, _, _, per_tile, texels = TexelStore.layout(self.n_views, planes, self.h,
                                                            self.w, levels)
            channels = planes + planes % 2
            halves = texels * channels
            table = self.n_views * self.n_lights * 64      # tabulated functions, generous
            # the store (written in place) and one view: its planes, their wavelet
            # synthesis and mip pyramid as float32, and the half words of a level
            nbytes = (self._store_bytes(planes, levels) + 3 * self.h * self.w * n_planes * 4
                      + per_tile * channels * 4 + table)
            check_store(self.filename, nbytes,
                        [halves // 2, per_tile * channels, self.h * self.w * n_planes],
                        what=f"render data ({self.n_views} views of {self.w} x {self.h} texels, "
                             f"{planes} planes, {levels} mip levels)")

        # -- light basis -------------------------------------------------------------
        def _basis(self, u, v):
            """The kind's light basis values at clamped paraboloid light coordinates."""
            return self.spec.render_basis(u, v)

        def _tabulated(self, view, lw):
            """The view's K tabulated functions at the light: ``lw`` = ``(light, weight)``
            pairs (the 3 barycentric corners, or one chosen light with weight 1)."""
            row = view * self.n_lights
            return self.table.blend([(row + li, wl) for li, wl in lw])

        # -- the BTF value ---------------------------------------------------------
        def _level(self, si):
            if self.levels == 1:
                return mi.Float(0.0)
            a = self.uvmap.linear(si.duv_dx)
            b = self.uvmap.linear(si.duv_dy)
            ax, ay = a.x * self.w, a.y * self.h
            bx, by = b.x * self.w, b.y * self.h
            # log2 of the longer footprint axis in texels, from its square (no sqrt)
            fp2 = dr.maximum(ax * ax + ay * ay, bx * bx + by * by)
            # no footprint (Mitsuba's path integrator passes none to BSDFs): mip_bias alone
            lod = dr.select(fp2 > 0, 0.5 * dr.log2(dr.maximum(fp2, 1e-38)), 0.0) + self.mip_bias
            return dr.clip(dr.round(lod), 0.0, float(self.levels - 1))

        def _coefficients(self, b):
            """Per stored plane: (accumulator, light-basis factor), from the kind.

            Accumulators: the file's 3 colour channels; for ``ptm-lrgb``
            luminance, then the 3 RGB planes.
            """
            return self.spec.plane_factors(self.plane_ids, b)

        def _value(self, si, wo, active, corners=None):
            # corners: the view corners of si.wi when the caller has them (_view_corners)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            (v0, v1, v2), (a0, a1, a2) = self._view_corners(wi) if corners is None else corners
            uv = self.uvmap(si.uv)
            u = uv.x - dr.floor(uv.x)
            v = uv.y - dr.floor(uv.y)
            level = self._level(si) if self.mipmap else mi.Float(0.0)
            lu, lv, fac = light_paraboloid_clamped(self.lights, wo_l, self.cosine_included)
            views = ((v0, a0), (v1, a1), (v2, a2))
            if self.store_kind == "principal":
                (l0, l1, l2), (b0, b1, b2) = self.lights.weights(lu, lv, clamped=True)
                lw = [(l0, b0), (l1, b1), (l2, b2)]
                rnd = None
                if self.filter_type == "stochastic":
                    # the btf BSDF's choices (choice.lookup_random): r0 view, r1 light,
                    # (r2, r3) the texel
                    r = lookup_random(si, wo, 4)
                    views = ((choose((v0, v1, v2), (a0, a1, a2), r[0]), 1.0),)
                    lw = [(choose((l0, l1, l2), (b0, b1, b2), r[1]), 1.0)]
                    rnd = (r[2], r[3])
                acc = self.principal.value(views, lw, level, u, v, ok, rnd)
                result = dr.maximum(mi.Color3f(acc[0], acc[1], acc[2]), 0.0) * (fac * self.scale)
                return dr.select(ok, result, 0.0), ok
            b = self._basis(lu, lv)
            lw = None
            if self.K:
                (l0, l1, l2), (b0, b1, b2) = self.lights.weights(lu, lv, clamped=True)
                lw = [(l0, b0), (l1, b1), (l2, b2)]
            groups = self.spec.stochastic_groups
            rnd = None
            if self.filter_type == "stochastic":
                # the btf BSDF's choices (choice.lookup_random): r0 view, r1 light, then
                # (r2, r3) the texel; kinds whose value multiplies accumulators read one
                # texel per factor (r4, r5, ...)
                r = lookup_random(si, wo, 2 + 2 * max(1, len(groups or ())))
                views = ((choose((v0, v1, v2), (a0, a1, a2), r[0]), 1.0),)
                if lw is not None:
                    lw = [(choose((l0, l1, l2), (b0, b1, b2), r[1]), 1.0)]
                rnd = [(r[2 + 2 * g], r[3 + 2 * g]) for g in range(max(1, len(groups or ())))]

            def accumulate(acc, vi, wv, bv):
                coef = self._coefficients(bv)
                if rnd is None or not groups:
                    self.store.accumulate(acc, vi, level, u, v, wv, coef, ok,
                                          None if rnd is None else rnd[0])
                    return
                for g, accs in enumerate(groups):    # one texel per factor of a product
                    sub = [c if c is not None and c[0] in accs else None for c in coef]
                    self.store.accumulate(acc, vi, level, u, v, wv, sub, ok, rnd[g])

            tabulated = (lambda vi: self._tabulated(vi, lw)) if self.K else None
            result = self.spec.texel_value(views, b, accumulate, tabulated)
            result = dr.maximum(result, 0.0) * (fac * self.scale)
            return dr.select(ok, result, 0.0), ok

        def texture_bytes(self) -> int:
            """Render-time memory: the principal planes (8 bits, all mip levels) and their
            table, or the coefficient planes (half floats, all mip levels) and the
            tabulated light functions."""
            if self.store_kind == "principal":
                return self.principal.nbytes()
            return self.store.nbytes() + (self.table.nbytes() if self.K else 0)

        def to_string(self):
            return (f"PWTBSDF[\n  filename = \"{self.filename}\",\n  kind = {self.kind},\n"
                    f"  name = \"{self.name}\",\n  resolution = {self.w} x {self.h},\n"
                    f"  views = {self.n_views},\n  lights = {self.n_lights},\n"
                    f"  store = {self._store_text()},\n"
                    f"  tabulated_functions = {self.K},\n"
                    f"  planes = {len(self.plane_ids)} of {self.n_basis * self.n_colour}"
                    f" (stored channels {self.channels}),\n"
                    f"  filter_type = {self.filter_type},\n"
                    f"  sampling = {self.sampling} (sampling_cosine = {self.sampling_cosine:g}),\n"
                    f"  mip_levels = {self.levels},\n  mip_bias = {self.mip_bias},\n"
                    f"  scale = {self.scale},\n  {self.uvmap},\n"
                    f"  two_sided = {self.two_sided},\n  file_bytes = {self.file_bytes},\n"
                    f"  texture_bytes = {self.texture_bytes()}\n]")

        def _store_text(self) -> str:
            if self.store_kind != "principal":
                return "coefficients (half-float planes)"
            src = (f"the file's" if self.rank_option == 0 and self.file_rank is not None
                   else "asked for" if self.rank_option else "default, the file names none")
            return f"principal (rank {self.rank}, {src}; 8-bit planes)"

    return PWTBSDF
