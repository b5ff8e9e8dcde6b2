"""Render Mitsuba scenes with the project's plugins, and save the images.

Example
-------
>>> parse_defines(["btf=a.pwt", "bsdf_type=pwt"])
{'btf': 'a.pwt', 'bsdf_type': 'pwt'}
"""

from __future__ import annotations

import os
import time

import drjit as dr

from pwt_mitsuba.atomic import atomic_output
from pwt_mitsuba.errors import BTFError

__all__ = ["parse_defines", "load_scene", "render", "save_image", "tonemap"]


def parse_defines(items) -> dict:
    """``["key=value", ...]`` (the ``-D`` options) -> dict."""
    out = {}
    for it in items or ():
        if "=" not in it:
            raise BTFError(None, f"-D expects key=value, got {it!r}")
        k, v = it.split("=", 1)
        if not k:
            raise BTFError(None, f"-D expects key=value, got {it!r}")
        out[k.strip()] = v
    return out


def load_scene(path, params: dict | None = None, variant: str | None = None):
    """Load a scene file with our plugins registered for ``variant``."""
    import mitsuba as mi
    import pwt_mitsuba
    from pwt_mitsuba.variants import ensure_variant
    ensure_variant(variant)
    pwt_mitsuba.register()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise BTFError(path, "scene file not found")
    params = {k: str(v) for k, v in (params or {}).items()}
    try:
        return mi.load_file(path, **params)
    except BTFError:
        raise
    except RuntimeError as e:
        raise BTFError(path, f"cannot load scene: {e}") from None


def render(scene, spp: int | None = None, seed: int = 0):
    """Render ``scene``; returns ``(image tensor [H, W, C], seconds)`` (synchronised)."""
    import mitsuba as mi
    t0 = time.perf_counter()
    img = mi.render(scene, spp=spp or 0, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    return img, time.perf_counter() - t0


def tonemap(img, exposure: float = 1.0):
    """Linear RGB -> display sRGB in [0, 1] (exposure, then clip, then sRGB curve)."""
    x = dr.clip(img * exposure, 0.0, 1.0)
    return dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(x, 1 / 2.4) - 0.055)


def save_image(img, path, png: bool = True, exposure: float = 1.0) -> list:
    """Write ``img`` as EXR at ``path`` (and a tone-mapped PNG beside it). Returns the paths."""
    import mitsuba as mi
    path = os.fspath(path)
    written = []
    rgb = img[..., :3] if img.shape[-1] > 3 else img
    with atomic_output(path) as tmp:
        mi.Bitmap(rgb).write(tmp, mi.Bitmap.FileFormat.OpenEXR)
    written.append(path)
    if png:
        p = os.path.splitext(path)[0] + ".png"
        bm = mi.Bitmap(tonemap(rgb, exposure)).convert(mi.Bitmap.PixelFormat.RGB,
                                                         mi.Struct.Type.UInt8, srgb_gamma=False)
        with atomic_output(p) as tmp:
            bm.write(tmp, mi.Bitmap.FileFormat.PNG)
        written.append(p)
    return written
