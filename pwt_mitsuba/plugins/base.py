"""The base class both BSDFs derive from, for the active variant
(:func:`measured_bsdf_base`).

It reads the common parameters (``filename``, ``scale``, ``two_sided``, ``uv_scale`` /
``to_uv``, ``filter_type``, ``sampling`` / ``sampling_cosine``), sets the flags, and
writes ``eval`` / ``pdf`` / ``eval_pdf`` / ``sample`` / ``traverse`` once over the
subclass's ``_value(si, wo, active)`` (linear sRGB), converted to the variant's
``Spectrum`` in one place, :func:`~pwt_mitsuba.plugins.spectrum.from_rgb`.  As Mitsuba's
``diffuse`` does, they return zero (``sample``: an invalid sample) for a ``BSDFContext``
that does not enable ``DiffuseReflection``.  Everything here must be called after
``mi.set_variant``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .choice import choose, lookup_random
from .frames import cosine_pdf, cosine_sample, local_directions, side_sample
from .lightsampler import LightSampler
from .options import filter_type, resolve_filename, sampling_options
from .spectrum import from_rgb
from .uvmap import UVMap

__all__ = ["measured_bsdf_base", "component_flags"]


_BASES = {}


def component_flags(two_sided: bool):
    """The flags of both BSDFs' one component: spatially varying diffuse reflection on
    the front side, and the back side when ``two_sided``."""
    flags = (mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
             | mi.BSDFFlags.SpatiallyVarying)
    return flags | mi.BSDFFlags.BackSide if two_sided else flags


def measured_bsdf_base():
    """The shared base class of the ``btf`` and ``pwt`` BSDFs for the active variant.

    Subclasses call ``_init_common(props, plugin)`` first, implement
    ``_value(si, wo, active) -> (value, valid)`` (the BTF value, cosine
    included) and finish with ``_set_flags()``.  (nanobind classes take one
    base only, so this is a per-variant base class rather than a mixin.)
    """
    variant = mi.variant()
    if variant in _BASES:
        return _BASES[variant]

    class MeasuredBSDF(mi.BSDF):
        def _init_common(self, props, plugin: str):
            """The parameters both BSDFs take (before the file is read)."""
            self.filename = resolve_filename(props, plugin)
            self.scale = mi.Float(float(props.get("scale", 1.0)))
            dr.make_opaque(self.scale)
            self.two_sided = bool(props.get("two_sided", False))
            self.uvmap = UVMap(props, plugin)
            self.filter_type = filter_type(props, plugin, self.filename)
            self.sampling, self.sampling_cosine = sampling_options(props, plugin, self.filename)
            self.sampler = None

        def _make_sampler(self, table, light_map):
            """``sampling="btf"``: the sampler of ``table`` (a SamplingTable)."""
            self.sampler_table = table
            self.sampler = LightSampler(table, light_map, self.cosine_included,
                                        self.sampling_cosine)

        def _set_flags(self):
            flags = component_flags(self.two_sided)
            self.m_flags, self.m_components = flags, [flags]

        def _view_corners(self, wi):
            """Barycentric view corners of the local view ``wi`` (upper hemisphere)."""
            return self.views.local_weights(wi)

        def _sampler_views(self, si, wo, corners):
            """The view corners the sampler mixes: the 3 corners, or with ``filter_type``
            stochastic the one view the value reads (:func:`~.choice.lookup_random`'s
            number 0 depends on the lookup's site only, so the ``sample`` and ``pdf`` of
            a path vertex use the same view: a valid density, read once)."""
            if self.filter_type != "stochastic":
                return corners
            (v0, v1, v2), (a0, a1, a2) = corners
            v = choose((v0, v1, v2), (a0, a1, a2), lookup_random(si, wo, 1)[0])
            return (v, v, v), (1.0, 0, 0)

        # _value is linear sRGB; from_rgb makes it the variant's Spectrum.  A context
        # without DiffuseReflection gets zeros, as from Mitsuba's diffuse BSDF.
        def eval(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return dr.zeros(mi.Spectrum)
            value, _ = self._value(si, wo, active)
            return from_rgb(value, si)

        def eval_pdf(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return dr.zeros(mi.Spectrum), mi.Float(0.0)
            if self.sampler is None:
                value, _ = self._value(si, wo, active)
                return from_rgb(value, si), cosine_pdf(si, wo, self.two_sided, active)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            corners = self._view_corners(wi)              # shared by value and density
            value, _ = self._value(si, wo, active, corners)
            views = self._sampler_views(si, wo, corners)
            return from_rgb(value, si), dr.select(ok, self.sampler.pdf(views, wo_l, ok), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return mi.Float(0.0)
            if self.sampler is None:
                return cosine_pdf(si, wo, self.two_sided, active)
            wi, wo_l, ok = local_directions(si, wo, self.two_sided, active)
            views = self._sampler_views(si, wo, self._view_corners(wi))
            return dr.select(ok, self.sampler.pdf(views, wo_l, ok), 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return dr.zeros(mi.BSDFSample3f), dr.zeros(mi.Spectrum)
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
            views = self._sampler_views(si, si.wi, corners)
            bs, ok = side_sample(si, self.two_sided, active,
                                 lambda act: self.sampler.sample(views, sample1, sample2, act))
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
