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

from pwt_mitsuba.atomic import atomic_output, check_output_path, is_stream_output, protect_input
from pwt_mitsuba.errors import BTFError

from .scene_errors import one_line

__all__ = ["parse_defines", "load_scene", "scene_inputs", "render", "save_image", "tonemap",
           "image_paths", "scene_error"]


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


def scene_inputs(path, params: dict | None = None) -> list:
    """The existing files a scene reads: the scene, parameter values naming files and
    string values / ``filename`` attributes of its XML (``$name`` substituted; relative
    names resolved against the scene's folder and the working folder)."""
    import re
    import xml.etree.ElementTree as ET
    path = os.fspath(path)
    params = {k: str(v) for k, v in (params or {}).items()}
    found = [path]
    values = list(params.values())
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, ValueError):
        root = None
    if root is not None:
        defaults = {e.get("name"): e.get("value") for e in root.iter("default")
                    if e.get("name") and e.get("value") is not None}
        subst = dict(defaults, **params)
        for e in root.iter():
            for attr in ("value", "filename"):
                v = e.get(attr)
                if v and (e.tag == "string" or attr == "filename"):
                    values.append(re.sub(r"\$(\w+)",
                                         lambda m: subst.get(m.group(1), m.group(0)), v))
    base = os.path.dirname(os.path.abspath(path))
    for v in values:
        v = v.strip()
        if not v:
            continue
        for cand in ((v,) if os.path.isabs(v) else (os.path.join(base, v), v)):
            if os.path.exists(cand) and cand not in found:
                found.append(cand)
    return found


def load_scene(path, params: dict | None = None, variant: str | None = None):
    """Load a scene file with our plugins registered for ``variant``.

    The scene and the files it names (:func:`scene_inputs`) are registered as
    inputs of this process, so no output may overwrite them."""
    import mitsuba as mi
    import pwt_mitsuba
    pwt_mitsuba.register(variant)       # refuses unsupported variants, then activates it
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise BTFError(path, "scene file not found")
    params = {k: str(v) for k, v in (params or {}).items()}
    for p in scene_inputs(path, params):
        protect_input(p)
    try:
        return mi.load_file(path, **params)
    except BTFError:
        raise
    except Exception as e:              # Mitsuba's parser errors, our plugins' refusals
        raise scene_error(path, e) from None


def scene_error(path, exc: BaseException, when: str = "") -> BTFError:
    """A :class:`BTFError` with the one-line form of Mitsuba's error ``exc`` about the scene
    ``path`` (:func:`encoder.scene_errors.one_line`); the full text is kept as its
    ``detail`` (printed by the tools with ``--debug`` / ``PWT_DEBUG=1``)."""
    import traceback
    err = BTFError(None, one_line(path, str(exc) or type(exc).__name__, when))
    err.path = os.fspath(path)
    err.detail = "".join(traceback.format_exception(exc))
    return err


def render(scene, spp: int | None = None, seed: int = 0, path=None):
    """Render ``scene``; returns ``(image tensor [H, W, C], seconds)`` (synchronised).

    An error raised while rendering (no integrator or sensor, a plugin failing) becomes
    a one-line :class:`BTFError` naming the scene file ``path``."""
    import mitsuba as mi
    t0 = time.perf_counter()
    try:
        img = mi.render(scene, spp=spp or 0, seed=seed)
        dr.eval(img)
        dr.sync_thread()
    except BTFError:
        raise
    except Exception as e:
        raise scene_error(path or "scene", e, "cannot render: ") from None
    return img, time.perf_counter() - t0


def tonemap(img, exposure: float = 1.0):
    """Linear RGB -> display sRGB in [0, 1] (exposure, then clip, then sRGB curve)."""
    x = dr.clip(img * exposure, 0.0, 1.0)
    return dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(x, 1 / 2.4) - 0.055)


def image_paths(path, png: bool = True, inputs=()) -> list:
    """The files :func:`save_image` writes for ``path`` (the EXR, then the PNG beside it),
    checked with :func:`~pwt_mitsuba.atomic.check_output_path` before anything is written.
    A character device or FIFO (``-o /dev/null``) gets the EXR only: nothing lies beside it."""
    path = os.fspath(path)
    paths = [path]
    if png and not is_stream_output(path):
        p = os.path.splitext(path)[0] + ".png"
        if os.path.abspath(p) == os.path.abspath(path):
            raise BTFError(path, "the EXR output must not end in .png (the tone-mapped PNG "
                                 "is written beside it); use .exr")
        paths.append(p)
    for p in paths:
        check_output_path(p, inputs)
    return paths


def save_image(img, path, png: bool = True, exposure: float = 1.0, inputs=()) -> list:
    """Write ``img`` as EXR at ``path`` (and a tone-mapped PNG beside it). Returns the paths.

    ``img``: ``[H, W, C]``; RGB (the first 3 of more channels) or, from mono
    variants, one luminance channel (written as a Y image, the PNG grey).

    Both paths are checked first: neither may be an input (``inputs`` or the registered
    ones), so nothing is written when one of them is."""
    import mitsuba as mi
    paths = image_paths(path, png, inputs)
    # rgb / spectral films give RGB (spectral: converted by the film); mono films give Y
    n = img.shape[-1] if len(img.shape) == 3 else 1
    rgb = img[..., :3] if n > 3 else (img[..., :1] if n == 2 else img)
    with atomic_output(paths[0], inputs) as tmp:
        mi.Bitmap(rgb).write(tmp, mi.Bitmap.FileFormat.OpenEXR)
    if len(paths) > 1:
        bm = mi.Bitmap(tonemap(rgb, exposure)).convert(mi.Bitmap.PixelFormat.RGB,
                                                         mi.Struct.Type.UInt8, srgb_gamma=False)
        with atomic_output(paths[1], inputs) as tmp:
            bm.write(tmp, mi.Bitmap.FileFormat.PNG)
    return paths
