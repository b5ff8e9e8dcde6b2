"""Image-space error metrics between a reference render and a test render.

All images are Dr.Jit tensors ``[H, W, 3]`` of linear RGB (Mitsuba renders; a mono
variant's grey renders are repeated into three channels by :func:`as_compute`).

* :func:`rmse`, :func:`psnr` -- on linear values; PSNR's peak is the
  reference's maximum;
* :func:`ssim` -- Wang et al. 2004 structural similarity on the luminance of
  the tone-mapped (clipped sRGB) images, 11 x 11 Gaussian window (sigma 1.5),
  K1 = 0.01, K2 = 0.03;
* :func:`flip` -- NVIDIA's HDR-FLIP (the ``flip-evaluator`` package) on the
  linear images; returns the mean and the magma-coloured error map.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> a = C.full((8, 8, 3), 0.5)
>>> rmse(a, a), round(ssim(a, a), 6)
(0.0, 1.0)
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C

__all__ = ["rmse", "psnr", "ssim", "flip", "abs_error_map", "as_compute"]


def as_compute(img):
    """An image tensor -> compute-backend tensor [H, W, 3]: RGB or RGBA as is, a grey
    image (1 channel, or 2 with alpha: the ``*_mono`` variants' renders) repeated into
    3 equal channels, so every metric reads it as that grey.

    >>> import numpy as np
    >>> as_compute(np.full((2, 3, 1), 0.25)).shape
    (2, 3, 3)
    """
    import numpy as np
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] == 0:
        raise ValueError(f"expected an [H, W, C] image, got shape {a.shape}")
    if a.shape[2] < 3:
        a = np.repeat(a[:, :, :1], 3, axis=2)
    return C.from_numpy(a[:, :, :3])


def _check(a, b):
    if tuple(a.shape) != tuple(b.shape):
        raise ValueError(f"images differ in shape: {tuple(a.shape)} vs {tuple(b.shape)}")


def _scalar(x) -> float:
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def rmse(ref, test) -> float:
    """Root mean square error over all pixels and channels (linear units)."""
    _check(ref, test)
    d = ref.array - test.array
    return math.sqrt(max(_scalar(dr.mean(d * d, axis=None)), 0.0))


def psnr(ref, test) -> float:
    """Peak signal-to-noise ratio in dB, peak = max of the reference (inf when equal)."""
    e = rmse(ref, test)
    peak = _scalar(dr.max(ref.array, axis=None))
    if e == 0.0:
        return float("inf")
    return 20.0 * math.log10(max(peak, 1e-12) / e)


def _luma_display(img):
    x = dr.clip(img.array, 0.0, 1.0)
    s = dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(x, 1 / 2.4) - 0.055)
    n = dr.width(s) // 3
    i = dr.arange(C.UInt32, n)
    r, g, b = (dr.gather(C.Float, s, 3 * i + k) for k in range(3))
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def _blur(x, h, w, sigma=1.5, radius=5):
    """Separable Gaussian blur with clamped borders (one gather per tap)."""
    taps = [math.exp(-0.5 * (k / sigma) ** 2) for k in range(-radius, radius + 1)]
    tot = sum(taps)
    taps = [t / tot for t in taps]
    i = dr.arange(C.UInt32, h * w)
    row = C.Int32(i // w)
    col = C.Int32(i % w)
    out = dr.zeros(C.Float, h * w)
    for k, t in zip(range(-radius, radius + 1), taps):
        c = dr.clip(col + k, 0, w - 1)
        out += t * dr.gather(C.Float, x, C.UInt32(row * w + c))
    x = out
    out = dr.zeros(C.Float, h * w)
    for k, t in zip(range(-radius, radius + 1), taps):
        r = dr.clip(row + k, 0, h - 1)
        out += t * dr.gather(C.Float, x, C.UInt32(r * w + col))
    return out


def ssim(ref, test) -> float:
    """Mean SSIM of the tone-mapped luminance (1.0 for identical images)."""
    _check(ref, test)
    h, w = ref.shape[0], ref.shape[1]
    x, y = _luma_display(ref), _luma_display(test)
    mx, my = _blur(x, h, w), _blur(y, h, w)
    # the per-pixel index clamped to 1: float32 cancellation in E[x^2] - E[x]^2 could put
    # a near-identical pair's index a few ulps above it
    sxx = _blur(x * x, h, w) - mx * mx
    syy = _blur(y * y, h, w) - my * my
    sxy = _blur(x * y, h, w) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return min(1.0, _scalar(dr.mean(dr.minimum(s, 1.0), axis=None)))


def flip(ref, test):
    """HDR-FLIP of two linear images: ``(mean, magma error map tensor [H, W, 3])``."""
    import numpy as np
    import flip_evaluator
    _check(ref, test)
    a = np.maximum(C.to_numpy(ref), 0.0)
    b = np.maximum(C.to_numpy(test), 0.0)
    emap, mean, _ = flip_evaluator.evaluate(a, b, "HDR", inputsRGB=False, applyMagma=True)
    return float(mean), C.from_numpy(np.asarray(emap, dtype=np.float32))


def abs_error_map(ref, test, scale: float | None = None):
    """Per-pixel |ref - test| (mean over channels) in a false-colour ramp.

    ``scale`` maps to the top of the ramp (default: the 99th-percentile-ish
    value max(err) / 2, so a few outliers do not flatten the map).  Returns
    ``(map [H, W, 3] in [0, 1], scale)``.
    """
    _check(ref, test)
    h, w = ref.shape[0], ref.shape[1]
    d = dr.abs(ref.array - test.array)
    i = dr.arange(C.UInt32, h * w)
    e = (dr.gather(C.Float, d, 3 * i) + dr.gather(C.Float, d, 3 * i + 1)
         + dr.gather(C.Float, d, 3 * i + 2)) / 3.0
    if scale is None:
        scale = max(_scalar(dr.max(e, axis=None)) * 0.5, 1e-12)
    t = dr.clip(e / scale, 0.0, 1.0)
    # black -> blue -> red -> yellow -> white ramp
    r = dr.clip(3.0 * t - 1.0, 0.0, 1.0)
    g = dr.clip(3.0 * t - 2.0, 0.0, 1.0) * 0.9 + dr.clip(3.0 * t - 1.5, 0.0, 1.0) * 0.1
    b = dr.clip(3.0 * t, 0.0, 1.0) - dr.clip(3.0 * t - 1.0, 0.0, 1.0) \
        + dr.clip(3.0 * t - 2.0, 0.0, 1.0)
    out = dr.zeros(C.Float, 3 * h * w)
    for k, ch in enumerate((r, g, b)):
        dr.scatter(out, ch, 3 * i + k)
    return C.TensorXf(out, shape=(h, w, 3)), scale
