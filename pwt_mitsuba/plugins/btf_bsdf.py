"""The ``btf`` BSDF: renders measured BTF data, uncompressed (the ground truth).

.. _bsdf-btf:

Measured BTF (:monosp:`btf`)
----------------------------

.. pluginparameters::

 * - filename
   - |string|
   - Any BTF the readers accept: UBO2003/ATRIUM zip, UBO2014 ``.btf``, an image
     folder, ``.rbtf``. (Default: none, required)
 * - scale
   - |float|
   - Multiplier of every value. (Default: 1.0)
   - |exposed|, |differentiable|
 * - uv_scale
   - |string|
   - One number or "su, sv": texture repeats per unit of the mesh's uv.
     (Default: 1)
 * - to_uv
   - |transform|
   - Affine uv transform, instead of ``uv_scale``. (Default: identity)
 * - two_sided
   - |bool|
   - Show the BTF on both sides of the surface. (Default: false)
 * - filter_type
   - |string|
   - ``bilinear`` or ``stochastic``: how the 3 x 3 direction corners and the
     4 texels are combined (below).  With ``stochastic`` a single ``eval`` is
     an unbiased estimate of the ``bilinear`` value; ask for ``bilinear`` for
     exact, deterministic values (decoder comparisons, gradients, checks
     against ``pwt-eval``). (Default: stochastic)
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
   - ``auto``, ``raw`` or ``factors``: the data kept for rendering (below).
     ``auto`` takes ``raw`` for the formats without factors (zip, image
     folders, ``.rbtf``); for UBO2014 files it takes ``raw`` when the raw
     store fits ``store_budget`` and the memory available, ``factors``
     otherwise.  ``factors`` on another format is an error.  (Default: auto)
 * - store_budget
   - |float|
   - With ``store`` ``auto`` and a UBO2014 file: the most memory, in GiB, the
     raw store may take (its bytes computed from the header, as the memory
     check below computes them); a number >= 0 (0: always ``factors``).
     (Default: 2)

The value returned by ``eval`` for view ``si.wi`` and light ``wo`` (shading
frame; the texture's u axis is +x) is the stored BTF value, which already
includes cos(theta_light): bilinear in space (periodic), and barycentric over
3 views x 3 lights of the Delaunay triangulation of the measured directions in
paraboloid space.  Views and lights beyond the measured range are pulled onto
its boundary; the light's cosine then scales the value so it falls to zero at
the horizon.  Samples come from routines the ``pwt`` BSDF shares (``sampling``
``btf``, below, or ``cosine``: cosine-weighted hemisphere directions), so renders
with the same seed trace the same paths.

``sampling`` ``btf`` draws light directions from the captured reflectance: the
per-view table of texel-averaged luminance over the measured lights that
:mod:`pwt_mitsuba.sampling` defines (and documents: the table, the density built from
it, why a Lambertian BTF is then sampled exactly cosine-weighted), mixed over the
lookup's three views by :class:`~pwt_mitsuba.plugins.lightsampler.LightSampler`, with
``sampling_cosine`` of the samples cosine-weighted; ``pdf`` is the mixture's exact
density.  This BSDF computes the table from its file with the code ``pwt-encode``
stores it with, so a ``.pwt`` and its ground truth sample the same directions.

``filter_type`` ``stochastic`` (the default; stochastic texture filtering, Pharr,
Wronski, Salvi and Fajardo 2024, "Filtering After Shading With Stochastic Texture
Filtering") replaces each blend by one corner chosen with its weight: one view
by its barycentric weight, one light by its barycentric weight and one texel
by its bilinear weights (column and row independently), so a lookup reads 1
image texel instead of 36 (``factors``: 1 U row and 1 SxV row instead of 9 +
4).  The estimate's expectation over the choices is the bilinear value (for
``factors`` with log-YUV / ``drr`` too: bilinear mode blends decoded
corners).  The random numbers are a hash of the lookup's inputs (the float
bits of ``si.p``, ``si.wi`` and ``si.uv``, and for the light choice ``wo`` too,
:func:`~pwt_mitsuba.plugins.choice.lookup_random`), shared with the ``pwt``
BSDF: for the same lookup both choose the same view, light and texel, so a
difference of the two renders still isolates the compression error, and
``eval``, ``sample`` and ``pdf`` see the same value for the same direction.
Each estimate is clamped at 0, as the blended value is in ``bilinear`` mode;
that clamp biases only lookups with a negative corner value (see
``docs/plugins.md``).  So a single ``eval`` is an unbiased estimate of the
``bilinear`` value, and a render converges to the same image: in the all-BTF
scene ``stochastic`` measured 1.7-2.2 x faster than ``bilinear`` with 13-25 %
lower image error at equal time (``bench/filtering.py``), hence the default.
``bilinear`` is for exact, smooth, deterministic values: comparisons with the
decoder and with ``pwt-eval``, gradients with respect to uv and directions,
value-by-value checks of ``btf`` against ``pwt``.

Two stores hold the data (``store``); both read the same 4 texel corners with
the same bilinear weights (:func:`~pwt_mitsuba.plugins.footprint.bilinear_footprint`)
and the same 3 x 3 direction corners:

* ``raw``: every view x light image decoded into half floats, texel-major
  with 3 channels padded to 4 (:mod:`pwt_mitsuba.plugins.texelstore`, the
  same store and lookup code as the ``pwt`` BSDF): ``n_views * n_lights * H *
  W * 8`` bytes (27 GB for a 400 x 400 x 151 x 151 UBO2014 capture).  A lookup
  reads 36 corners of 2 32-bit words.  A store larger than the available
  memory is refused from the header, with the conversion that avoids it.
* ``factors`` (UBO2014 DFMF and FMF files): the file's U and SxV factors as
  half floats (:mod:`pwt_mitsuba.plugins.factorstore`), about the file's size
  (``(n_views * n_lights + H * W) * (K_0 + K_1 + K_2) * 2`` bytes for DFMF).  A
  lookup forms the dot products: for linear colour models (0 RGB, 1 YUV, FMF
  without dynamic range reduction) it blends the 4 SxV rows, dots them with
  the 9 U rows and converts the blended channels, ``13 K`` multiply-adds per
  channel; for log-YUV (11) and FMF ``drr`` it decodes each of the 36 corners
  (as the raw store holds decoded values) before blending, ``36 K`` per
  channel.  Both agree with the raw store to half-float rounding (tested).

``store`` ``auto`` on a UBO2014 file takes the raw store when its bytes --
``n_views * n_lights * H * W * 8`` plus one view decoded as float32, the count
the memory check uses, computed from the header before anything is allocated --
are at most ``store_budget`` GiB and pass that check (the memory available now),
else the factors; it logs its choice and why at Info, and ``to_string`` shows
it.  The raw store makes the ground truth's lookup a plain read with no
per-lookup arithmetic (the factors cost ``13 K`` to ``36 K`` multiply-adds per
channel), so that the ground truth is not what slows a comparison with a
compressed file.  The default budget, 2 GiB, holds the raw store of a
151 x 151 direction capture up to about 108 x 108 texels and of an 81 x 81 one
up to about 200 x 200 (the crops, tiles and synthetic captures compared here),
is below the 3 GiB the ``pwt`` BSDF allows its own store (``mip_levels`` auto),
so the two stores of a comparison stay within 5 GiB, and keeps a full-size UBO2014 capture
(400 x 400 x 151 x 151: 27.5 GiB raw) on its factors (53 MB at K = 48).
Decoding into the raw store costs one matrix product per view at load.

.. tabs::

    .. code-tab:: xml

        <bsdf type="btf">
            <string name="filename" value="corduroy.rbtf"/>
            <string name="uv_scale" value="4"/>
            <string name="sampling" value="cosine"/>   <!-- the default is btf -->
        </bsdf>
        <bsdf type="btf">
            <string name="filename" value="leather.btf"/>   <!-- DFMF: auto -->
            <string name="filter_type" value="bilinear"/>   <!-- exact values -->
        </bsdf>

    .. code-tab:: python

        'type': 'btf',
        'filename': 'corduroy.rbtf',
        'uv_scale': '4',
        'sampling': 'cosine'    # the default is btf

        # a UBO2014 DFMF: decoded when the raw store fits store_budget (auto, the
        # default), or always from its factors
        {'type': 'btf', 'filename': 'leather.btf', 'store': 'factors'}
"""

from __future__ import annotations

import math
import os

import drjit as dr
import mitsuba as mi

from ..dirmap import DirectionMap
from ..errors import BTFError
from ..formats import open_btf
from ..formats.ubo2014 import UBO2014BTF
from ..limits import check_store, format_bytes
from ..sampling import SamplingTable, light_table, view_row
from .base import measured_bsdf_base
from .choice import choose, lookup_random
from .dirtables import DirectionTables, light_paraboloid_clamped
from .factorstore import FactorStore
from .frames import local_directions
from .texelstore import TexelStore

__all__ = ["make_class", "STORES", "DEFAULT_STORE_BUDGET", "store_budget"]

#: values of the ``store`` parameter
STORES = ("auto", "raw", "factors")
#: the ``store_budget`` parameter's default, in GiB (why: the module docstring)
DEFAULT_STORE_BUDGET = 2.0


def store_budget(props, path=None) -> float:
    """The ``store_budget`` parameter in GiB: a number >= 0 (a numeric string too; ``inf``:
    no budget, only the memory check); :class:`BTFError` naming the file otherwise.

    >>> store_budget({})
    2.0
    >>> store_budget({"store_budget": "0.5"})
    0.5
    >>> store_budget({"store_budget": -1}, "x.btf")
    Traceback (most recent call last):
    ...
    pwt_mitsuba.errors.BTFError: x.btf: btf: store_budget must be a number of GiB >= 0, not -1
    """
    val = props.get("store_budget", DEFAULT_STORE_BUDGET)
    num = None
    if isinstance(val, (int, float)) and not isinstance(val, bool):
        num = float(val)
    elif isinstance(val, str):
        try:
            num = float(val.strip())
        except ValueError:
            num = None
    if num is None or math.isnan(num) or num < 0:
        raise BTFError(path, f"btf: store_budget must be a number of GiB >= 0, not {val!r:.40}")
    return num


def make_class():
    """Build the ``btf`` BSDF class for the active variant."""

    class BTFBSDF(measured_bsdf_base()):
        __doc__ = __doc__

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self._init_common(props, "btf")
            want = str(props.get("store", "auto")).strip().lower()
            if want not in STORES:
                raise BTFError(self.filename, f"btf: store must be one of "
                                              f"{', '.join(STORES)}, not {want!r}")
            self.store_budget = store_budget(props, self.filename)
            with open_btf(self.filename) as btf:
                self.name = btf.name
                self.format = btf.format
                self.w, self.h = btf.width, btf.height
                self.n_views, self.n_lights = btf.n_views, btf.n_lights
                self.cosine_included = btf.cosine_included
                factorised = isinstance(btf, UBO2014BTF)
                if want == "factors" and not factorised:
                    raise BTFError(self.filename, f"btf: store \"factors\" needs a UBO2014 "
                                                  f"DFMF or FMF file; this is {btf.format}")
                self.store_kind, self.store_reason = want, None
                if want == "auto":
                    self.store_kind, self.store_reason = self._auto_store(factorised)
                    mi.Log(mi.LogLevel.Info, f"btf: {self.filename}: store \"auto\" chose "
                                             f"{self.store_kind}: {self.store_reason}")
                if self.store_kind == "factors":
                    self._check_factor_memory(btf)
                else:
                    self._check_memory(factorised)
                self.views = DirectionTables(DirectionMap(btf.view_dirs, path=self.filename))
                light_map = DirectionMap(btf.light_dirs, path=self.filename)
                self.lights = DirectionTables(light_map)
                rows = []                  # the sampling table, with the raw store's decode
                try:
                    if self.store_kind == "factors":
                        # U rows lv = view * n_lights + light, SxV rows xy = y * W + x
                        self.store = FactorStore(btf.factors(), self.n_views * self.n_lights,
                                                 self.w, self.h)
                    else:
                        # tile (view, light) = view * n_lights + light, RGB texel-major
                        self.store = TexelStore.from_texel_images(
                            self._views_and_rows(btf, rows), self.n_views * self.n_lights, 3,
                            self.h, self.w)
                except ValueError as e:          # the stores' checks
                    raise BTFError(self.filename, f"cannot build the render data: {e}") \
                        from None
                if self.sampling == "btf":
                    # the encoder's table (pwt_mitsuba.sampling) from the same data: the
                    # pwt BSDF of a file encoded from this one samples the same directions
                    table = (SamplingTable(rows, self.n_views, self.n_lights, self.filename)
                             if self.store_kind == "raw" else light_table(btf, progress=False))
                    self._make_sampler(table, light_map)
            self._set_flags()

        def _views_and_rows(self, btf, rows):
            """The views for the raw store; with ``sampling="btf"`` each view's sampling
            table row is appended to ``rows`` on the way (:func:`~pwt_mitsuba.sampling.view_row`)."""
            for i, t in btf.views():
                if self.sampling == "btf":
                    rows.extend(view_row(btf, i, t))
                yield t

        def _convert_remedy(self):
            src = self.filename.rstrip("/")
            out = os.path.splitext(src)[0] + ".btf"
            if os.path.abspath(out) == os.path.abspath(src):
                out = os.path.splitext(src)[0] + "-k.btf"
            return (f"convert to a factorised DFMF with `pwt-convert {src} -o {out} "
                    f"--components K` (e.g. K = 48) and render {out}, which the btf BSDF "
                    f"renders from its factors")

        def _raw_need(self):
            """``(bytes, array sizes, description)`` of the raw store, from the header alone:
            the store (4 half floats per texel) and one view's images as float32."""
            texels = self.n_views * self.n_lights * self.h * self.w
            view_floats = self.n_lights * self.h * self.w * 3
            return (texels * 8 + view_floats * 4, [texels * 4, view_floats],
                    f"raw texel store ({self.n_views} views x {self.n_lights} lights "
                    f"of {self.w} x {self.h} texels)")

        def _auto_store(self, factorised: bool):
            """``store="auto"``: ``(store, why)``.  A UBO2014 file takes the raw store when
            its bytes (:meth:`_raw_need`) fit ``store_budget`` and pass the memory check
            :meth:`_check_memory` makes, else its factors; other formats take raw."""
            if not factorised:
                return "raw", f"{self.format} has no factors"
            nbytes, elements, what = self._raw_need()
            budget = f"store_budget {self.store_budget:g} GiB"
            if nbytes > self.store_budget * (1 << 30):
                return "factors", f"the raw store needs {format_bytes(nbytes)}, more than {budget}"
            try:
                check_store(self.filename, nbytes, elements, what=what)
            except BTFError as e:               # auto never picks what the check refuses
                return "factors", f"the raw store fits {budget}, but {e.problem}"
            return "raw", f"the raw store needs {format_bytes(nbytes)}, within {budget} and the " \
                          f"memory available"

        def _check_memory(self, factorised: bool):
            """Refuse, from the header alone, a raw store that cannot be allocated."""
            nbytes, elements, what = self._raw_need()
            remedy = (f"leave store at \"auto\" (or \"factors\"): this {self.format} file "
                      f"renders from its factors" if factorised else self._convert_remedy())
            check_store(self.filename, nbytes, elements, what=what, remedy=remedy)

        def _check_factor_memory(self, btf):
            """Refuse, from the header alone, a factor store that cannot be allocated."""
            interleave = 1 if btf.variant == "DFMF" else 3
            render, peak, big = FactorStore.estimate(
                btf.components, interleave, self.n_views * self.n_lights, self.w * self.h,
                dr.is_jit_v(mi.Float))
            ks = "+".join(str(k) for k in btf.components)
            src = self.filename
            out = os.path.splitext(src)[0] + "-k.btf"
            check_store(self.filename, peak, [big],
                        what=f"factor store (K = {ks}, {self.n_views} views x {self.n_lights} "
                             f"lights, {self.w} x {self.h} texels; {render} bytes to render)",
                        remedy=f"write fewer components with `pwt-convert {src} -o {out} "
                               f"--components K` and render {out}")

        # -- the BTF value ---------------------------------------------------------
        def _value(self, si, wo, active, corners=None):
            # corners: the view corners of si.wi when the caller has them (_view_corners)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            (v0, v1, v2), (a0, a1, a2) = self._view_corners(wi) if corners is None else corners
            lu, lv, fac = light_paraboloid_clamped(self.lights, wo_l, self.cosine_included)
            (l0, l1, l2), (b0, b1, b2) = self.lights.weights(lu, lv, clamped=True)
            uv = self.uvmap(si.uv)
            u = uv.x - dr.floor(uv.x)
            v = uv.y - dr.floor(uv.y)
            rnd = None
            if self.filter_type == "stochastic":
                # one view, one light, one texel, each by its weight (choice.lookup_random)
                r = lookup_random(si, wo)
                vi = choose((v0, v1, v2), (a0, a1, a2), r[0])
                li = choose((l0, l1, l2), (b0, b1, b2), r[1])
                corners = [(vi * self.n_lights + li, 1.0)]
                rnd = (r[2], r[3])
            else:
                corners = [(vi * self.n_lights + li, wv * wl)
                           for vi, wv in ((v0, a0), (v1, a1), (v2, a2))
                           for li, wl in ((l0, b0), (l1, b1), (l2, b2))]
            if self.store_kind == "factors":
                acc = self.store.lookup(corners, u, v, ok, rnd)
            else:
                acc = [mi.Float(0.0) for _ in range(3)]
                rgb = [(0, 1.0), (1, 1.0), (2, 1.0)]
                level = mi.Float(0.0)
                for tile, w in corners:
                    self.store.accumulate(acc, tile, level, u, v, w, rgb, ok, rnd)
            result = dr.maximum(mi.Color3f(acc[0], acc[1], acc[2]), 0.0) * (fac * self.scale)
            return dr.select(ok, result, 0.0), ok

        def texture_bytes(self) -> int:
            """Render-time memory of the data: the raw store (half floats, 3 channels
            padded to 4) or the factor store (half-float U and SxV records)."""
            return self.store.nbytes()

        def to_string(self):
            store = ("factors (" + repr(self.store) + ")" if self.store_kind == "factors"
                     else "raw (half-float texels, 3 channels padded to 4)")
            if self.store_reason is not None:
                store += f", chosen by auto: {self.store_reason}"
            return (f"BTFBSDF[\n  filename = \"{self.filename}\",\n  name = \"{self.name}\",\n"
                    f"  resolution = {self.w} x {self.h},\n  views = {self.n_views},\n"
                    f"  lights = {self.n_lights},\n  store = {store},\n"
                    f"  store_budget = {self.store_budget:g} GiB,\n"
                    f"  filter_type = {self.filter_type},\n"
                    f"  sampling = {self.sampling} (sampling_cosine = {self.sampling_cosine:g}),\n"
                    f"  scale = {self.scale},\n"
                    f"  {self.uvmap},\n  two_sided = {self.two_sided},\n"
                    f"  texture_bytes = {self.texture_bytes()}\n]")

    return BTFBSDF
