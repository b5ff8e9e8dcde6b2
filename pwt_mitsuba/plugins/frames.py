"""Directions in the shading frame and the cosine-weighted sampling both BSDFs share.

* :func:`local_directions` -- view (``si.wi``) and light (``wo``) in the shading frame,
  mirrored to the upper hemisphere for two-sided materials, with the mask "both
  cosines positive";
* :func:`side_sample` -- a sample on the side of ``si.wi`` from any upper-hemisphere
  draw (cosine-weighted, or :class:`~pwt_mitsuba.plugins.lightsampler.LightSampler`'s);
* :func:`cosine_sample` / :func:`cosine_pdf` -- the one cosine-weighted hemisphere
  sampling routine both plugins use, so two renders with the same seed trace the same
  paths and their difference isolates the compression error.

Everything here must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

__all__ = ["local_directions", "side_sample", "cosine_sample", "cosine_pdf"]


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
