"""Mip pyramids of coefficient planes for the ``pwt`` BSDF.

Level ``l`` of a view is an ``(H >> l) x (W >> l)`` image per plane; the
plugin stores all levels of all views in one
:class:`~pwt_mitsuba.plugins.texelstore.TexelStore`.

The coarse levels are **partial reconstructions of the wavelet tree**: level
``l`` is the low-pass band of ``l`` analysis steps of the file's own wavelet,
divided by its DC gain to the ``l``-th power
(:func:`~pwt_mitsuba.wavelets.lowpass_gain`: 2 for Haar, 1.922 for CDF 9/7), so
every level keeps the image's mean.  For a perfect-reconstruction wavelet this equals
reconstructing only the top of the stored packet tree (analysis undoes
synthesis exactly), and it is a better minification than box-filtered
mipmaps; PTM and PCA files (no wavelet) use Haar, i.e. box filtering.

Example
-------
>>> max_levels(8, 4)
3
"""

from __future__ import annotations


import drjit as dr

from .. import compute as C
from .. import wavelets

__all__ = ["mip_chain", "max_levels"]


def max_levels(height: int, width: int) -> int:
    """Number of mip levels down to a 1-texel side (sizes halve while even)."""
    n = 1
    h, w = height, width
    while h % 2 == 0 and w % 2 == 0 and h > 1 and w > 1:
        h, w = h // 2, w // 2
        n += 1
    return n


def mip_chain(planes, levels: int, wavelet: str):
    """``[P, H, W]`` planes -> list of ``levels`` tensors ``[P, H >> l, W >> l]``."""
    out = [planes]
    cur = planes
    inv = 1.0 / wavelets.lowpass_gain(wavelet)
    for _ in range(1, levels):
        p, h, w = cur.shape
        c = wavelets.wp_decompose(C.TensorXf(cur.array, shape=(p, h, w, 1)), wavelet, 1)
        # subband 0 of each plane ([P, 4, h/2, w/2, 1]) is the low-pass band; dividing by
        # its DC gain keeps the mean
        n = (h // 2) * (w // 2)
        idx = dr.arange(C.UInt32, p * n)
        k = idx // n
        low = dr.gather(C.Float, c.array, k * (4 * n) + (idx - k * n)) * inv
        cur = C.TensorXf(low, shape=(p, h // 2, w // 2))
        dr.eval(cur)
        out.append(cur)
    return out
