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

The value returned by ``eval`` for view ``si.wi`` and light ``wo`` (shading
frame; the texture's u axis is +x) is the stored BTF value, which already
includes cos(theta_light): bilinear in space (periodic), and barycentric over
3 views x 3 lights of the Delaunay triangulation of the measured directions in
paraboloid space.  Views and lights beyond the measured range are pulled onto
its boundary; the light's cosine then scales the value so it falls to zero at
the horizon.  Samples are cosine-weighted hemisphere directions, from the
routine the ``pwt`` BSDF shares, so renders with the same seed trace the same
paths.  The data is kept as half floats, texel-major with 3 channels padded to 4
(:mod:`pwt_mitsuba.plugins.texelstore`, the same store and lookup code as the
``pwt`` BSDF): ``n_views * n_lights * H * W * 8`` bytes.

.. tabs::

    .. code-tab:: xml

        <bsdf type="btf">
            <string name="filename" value="corduroy.rbtf"/>
            <string name="uv_scale" value="4"/>
        </bsdf>

    .. code-tab:: python

        'type': 'btf',
        'filename': 'corduroy.rbtf',
        'uv_scale': '4'
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..dirmap import DirectionMap
from ..errors import BTFError
from ..formats import open_btf
from .common import (DirectionTables, light_paraboloid_clamped, local_directions,
                     measured_bsdf_base)
from ..limits import check_store
from .texelstore import TexelStore

__all__ = ["make_class"]


def make_class():
    """Build the ``btf`` BSDF class for the active variant."""

    class BTFBSDF(measured_bsdf_base()):
        __doc__ = __doc__

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self._init_common(props, "btf")
            with open_btf(self.filename) as btf:
                self.name = btf.name
                self.w, self.h = btf.width, btf.height
                self.n_views, self.n_lights = btf.n_views, btf.n_lights
                self.cosine_included = btf.cosine_included
                self._check_memory()
                self.views = DirectionTables(DirectionMap(btf.view_dirs, path=self.filename))
                self.lights = DirectionTables(DirectionMap(btf.light_dirs, path=self.filename))
                # tile (view, light) = view * n_lights + light, RGB texel-major
                try:
                    self.store = TexelStore.from_texel_images(
                        (t for _, t in btf.views()), self.n_views * self.n_lights, 3,
                        self.h, self.w)
                except ValueError as e:          # the texel store's checks
                    raise BTFError(self.filename, f"cannot build the render data: {e}") \
                        from None
            self._set_flags()

        def _check_memory(self):
            """Refuse, from the header alone, a raw store that cannot be allocated."""
            tiles = self.n_views * self.n_lights
            texels = tiles * self.h * self.w
            # the store (4 half floats per texel) and one view's images as float32
            view_floats = self.n_lights * self.h * self.w * 3
            nbytes = texels * 8 + view_floats * 4
            check_store(self.filename, nbytes, [texels * 4, view_floats],
                        what=f"raw texel store ({self.n_views} views x {self.n_lights} lights "
                             f"of {self.w} x {self.h} texels)",
                        remedy=f"convert to a factorised DFMF with `pwt-convert "
                               f"{self.filename} -o {self.filename}.btf --components K` "
                               f"and render that")

        # -- the BTF value ---------------------------------------------------------
        def _value(self, si, wo, active):
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            d = 1.0 + dr.maximum(wi.z, 0.0)
            (v0, v1, v2), (a0, a1, a2) = self.views.weights(wi.x / d, wi.y / d)
            lu, lv, fac = light_paraboloid_clamped(self.lights, wo_l, self.cosine_included)
            (l0, l1, l2), (b0, b1, b2) = self.lights.weights(lu, lv, clamped=True)
            uv = self.uvmap(si.uv)
            u = uv.x - dr.floor(uv.x)
            v = uv.y - dr.floor(uv.y)
            acc = [mi.Float(0.0) for _ in range(3)]
            rgb = [(0, 1.0), (1, 1.0), (2, 1.0)]
            level = mi.Float(0.0)
            for vi, wv in ((v0, a0), (v1, a1), (v2, a2)):
                for li, wl in ((l0, b0), (l1, b1), (l2, b2)):
                    self.store.accumulate(acc, vi * self.n_lights + li, level, u, v, wv * wl,
                                          rgb, ok)
            result = dr.maximum(mi.Color3f(acc[0], acc[1], acc[2]), 0.0) * (fac * self.scale)
            return dr.select(ok, result, 0.0), ok

        def texture_bytes(self) -> int:
            """Render-time memory of the data: half floats, 3 channels padded to 4."""
            return self.store.nbytes()

        def to_string(self):
            return (f"BTFBSDF[\n  filename = \"{self.filename}\",\n  name = \"{self.name}\",\n"
                    f"  resolution = {self.w} x {self.h},\n  views = {self.n_views},\n"
                    f"  lights = {self.n_lights},\n  scale = {self.scale},\n"
                    f"  {self.uvmap},\n  two_sided = {self.two_sided},\n"
                    f"  texture_bytes = {self.texture_bytes()}\n]")

    return BTFBSDF
