"""Micro-geometry materials of the synthetic BTF generator.

A :class:`Material` is everything the measurement needs to know about a
sample: a **periodic height field** over the unit tile (heights in tile
widths), a **spatially varying albedo** (linear RGB), and a **layer**, the
Mitsuba BSDF that the albedo feeds (:class:`Layer`: Lambertian, rough plastic
or rough conductor).  Height and albedo are either procedural functions of
``(u, v)`` in [0, 1)^2, computed with Dr.Jit arrays of
:mod:`pwt_mitsuba.compute` over all texels at once, or images a user passes
(:func:`from_images`).

Built-in materials (:data:`MATERIALS`), each stressing something different:

``corduroy``
    ridged fabric, deep narrow valleys between wales: strong parallax.
``leather``
    embossed grain (domed cells between creases) under mild gloss.
``brushed_metal``
    aluminium with fine brushing and engraved V-grooves: anisotropic
    highlight, shadowed grooves.
``pebbles``
    a mosaic of domed pebbles of varied colour in mortar: deep shadows.
``glazed_tiles``
    glossy glazed ceramic tiles of varied colour with bevelled edges in matt
    grout: a sharp, moving highlight (glossy, like ``brushed_metal``).
``flat``
    a flat grey Lambertian tile (the reference of the physics tests).

Every built-in takes parameters (``Material.params``; see
``describe(name)``) that :func:`material` overrides by keyword, e.g.
``material("corduroy", wales=8, depth=0.1)``.

Example
-------
>>> m = material("pebbles", cells=4)
>>> h = m.height_map(16)
>>> h.shape, dr.min(h.array)[0] >= 0.0
((16, 16), True)
>>> m.albedo_map(8).shape
(8, 8, 3)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.errors import BTFError

from .builtin import BUILTIN, flat_albedo, flat_height
from .patterns import lattice, sample

__all__ = ["Layer", "Material", "MATERIALS", "material", "from_images", "describe"]

LAYER_KINDS = ("diffuse", "roughplastic", "roughconductor")


@dataclass(frozen=True)
class Layer:
    """The BSDF a material's surface is made of (a Mitsuba plugin).

    Attributes
    ----------
    kind : {"diffuse", "roughplastic", "roughconductor"}
        ``diffuse``: Lambertian with reflectance = albedo.
        ``roughplastic``: a dielectric coating of roughness ``alpha`` and index
        ``int_ior`` over a Lambertian base of reflectance = albedo.
        ``roughconductor``: a metal (``conductor``, a Mitsuba material name such
        as ``"Al"``, ``"Cu"``, ``"Au"``) whose specular reflectance is scaled by
        the albedo; anisotropic when ``alpha_u != alpha_v`` (``alpha_u`` acts
        along +x, the tile's u axis).
    alpha, alpha_u, alpha_v : float
        GGX roughness; ``alpha_u`` / ``alpha_v`` default to ``alpha``.
    int_ior : float
        Interior index of refraction of the plastic coating.
    conductor : str
        Mitsuba conductor name.
    """

    kind: str = "diffuse"
    alpha: float = 0.3
    alpha_u: float | None = None
    alpha_v: float | None = None
    int_ior: float = 1.5
    conductor: str = "Al"

    def __post_init__(self):
        if self.kind not in LAYER_KINDS:
            raise BTFError(None, f"unknown layer kind {self.kind!r}; use one of "
                                 f"{', '.join(LAYER_KINDS)}")
        for name in ("alpha", "alpha_u", "alpha_v"):
            a = getattr(self, name)
            if a is not None and not (math.isfinite(a) and 1e-4 <= a <= 1.0):
                raise BTFError(None, f"layer {name}={a} must lie in [1e-4, 1]")
        if not (math.isfinite(self.int_ior) and 1.0 < self.int_ior < 4.0):
            raise BTFError(None, f"layer int_ior={self.int_ior} must lie in (1, 4)")

    def bsdf_dict(self, albedo_texture: dict) -> dict:
        """The ``mi.load_dict`` description of this layer over an albedo texture."""
        if self.kind == "diffuse":
            return {"type": "diffuse", "reflectance": albedo_texture}
        if self.kind == "roughplastic":
            return {"type": "roughplastic", "distribution": "ggx", "alpha": self.alpha,
                    "int_ior": self.int_ior, "diffuse_reflectance": albedo_texture}
        au = self.alpha if self.alpha_u is None else self.alpha_u
        av = self.alpha if self.alpha_v is None else self.alpha_v
        return {"type": "roughconductor", "distribution": "ggx", "material": self.conductor,
                "alpha_u": au, "alpha_v": av, "specular_reflectance": albedo_texture}

    def to_json(self) -> dict:
        return {"kind": self.kind, "alpha": self.alpha, "alpha_u": self.alpha_u,
                "alpha_v": self.alpha_v, "int_ior": self.int_ior, "conductor": self.conductor}


@dataclass(frozen=True)
class Material:
    """A periodic micro-geometry sample.

    Attributes
    ----------
    name : str
    height : callable or TensorXf
        ``height(u, v, params) -> Float`` (tile widths, periodic with period 1
        in u and v), or a tensor ``[rows, cols]`` sampled over the tile (row 0
        at v = 0, the tile's -y edge).
    albedo : callable or TensorXf
        ``albedo(u, v, params) -> (r, g, b)`` of Floats in [0, 1], or a tensor
        ``[rows, cols, 3]`` (row 0 at v = 0).
    layer : Layer
    params : dict
        Parameters of the procedural functions.
    height_scale : float
        Multiplies every height.
    description : str
    """

    name: str
    height: object
    albedo: object
    layer: Layer = field(default_factory=Layer)
    params: dict = field(default_factory=dict)
    height_scale: float = 1.0
    description: str = ""

    def with_options(self, *, layer: Layer | None = None, height_scale: float | None = None,
                     **params) -> "Material":
        """A copy with some procedural parameters, the layer or the height scale changed."""
        unknown = set(params) - set(self.params)
        if unknown:
            raise BTFError(None, f"material {self.name!r} has no parameter(s) "
                                 f"{', '.join(sorted(unknown))}; it takes "
                                 f"{', '.join(sorted(self.params)) or 'none'}")
        new = dict(self.params)
        for k, v in params.items():
            new[k] = _convert(self.name, k, v, self.params[k])
        return replace(self, params=new, layer=layer or self.layer,
                       height_scale=(self.height_scale if height_scale is None
                                     else float(height_scale)))

    # -- rasterisation ---------------------------------------------------------
    def height_map(self, res: int) -> "C.TensorXf":
        """Heights at the lattice points ``(i / res, j / res)``: tensor ``[res, res]``.

        Row ``j`` holds v = j / res; the lattice is periodic (point ``res`` is
        point 0), which is what the tiled mesh needs.
        """
        u, v = lattice(res, res, 0.0)
        if callable(self.height):
            h = self.height(u, v, self.params)
        else:
            h = sample(self.height, u, v, 1)[0]
        h = C.Float(h) * float(self.height_scale)
        t = C.TensorXf(h, shape=(res, res))
        if not C.all_finite(t):
            raise BTFError(None, f"material {self.name!r}: height field holds NaN or Inf")
        return t

    def albedo_map(self, res: int) -> "C.TensorXf":
        """Albedo at the centres of a ``res x res`` texture: tensor ``[res, res, 3]``."""
        if not callable(self.albedo):
            return self.albedo
        u, v = lattice(res, res, 0.5)
        r, g, b = self.albedo(u, v, self.params)
        n = res * res
        out = dr.zeros(C.Float, 3 * n)
        idx = dr.arange(C.UInt32, n) * 3
        for c, ch in enumerate((r, g, b)):
            ch = dr.clip(C.Float(ch) + dr.zeros(C.Float, n), 0.0, 1.0)
            dr.scatter(out, ch, idx + c)
        return C.TensorXf(out, shape=(res, res, 3))

    def to_json(self) -> dict:
        return {"name": self.name, "params": dict(self.params), "height_scale": self.height_scale,
                "layer": self.layer.to_json(), "description": self.description,
                "height": "procedural" if callable(self.height) else "image",
                "albedo": "procedural" if callable(self.albedo) else "image"}


def _convert(name, key, value, default):
    """A parameter value (number or string) in the type of its default."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise BTFError(None, f"material {name!r}: parameter {key}={value!r} "
                             f"is not a number") from None
    if not math.isfinite(f):
        raise BTFError(None, f"material {name!r}: parameter {key}={value!r} is not finite")
    if isinstance(default, int):
        if not f.is_integer():
            raise BTFError(None, f"material {name!r}: parameter {key}={value!r} must be an integer")
        return int(f)
    return f


#: Names of the built-in materials.
MATERIALS = tuple(BUILTIN)


def material(name: str, *, layer: Layer | None = None, height_scale: float | None = None,
             **params) -> Material:
    """A built-in material by name, with parameters overridden by keyword.

    Raises :class:`BTFError` for an unknown name or parameter.
    """
    if isinstance(name, Material):
        return name.with_options(layer=layer, height_scale=height_scale, **params)
    if name not in BUILTIN:
        raise BTFError(None, f"unknown material {name!r}; built-in materials: "
                             f"{', '.join(MATERIALS)} (or pass --height/--albedo images)")
    spec = BUILTIN[name]
    m = Material(name=name, height=spec["height"], albedo=spec["albedo"],
                 layer=Layer(**spec["layer"]),
                 params=dict(spec["params"]), description=spec["description"])
    return m.with_options(layer=layer, height_scale=height_scale, **params)


def describe(name: str) -> str:
    """One line: the material's description and its parameters with defaults."""
    m = material(name)
    ps = ", ".join(f"{k}={v}" for k, v in m.params.items())
    return f"{name}: {m.description} [{m.layer.kind}] ({ps})"


def _read_image(path, what: str):
    """Read an image file as linear float32 numpy data [rows, cols, ch] (I/O boundary)."""
    import numpy as np
    import mitsuba as mi
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise BTFError(path, f"{what} image does not exist")
    try:
        bmp = mi.Bitmap(path)
    except Exception as e:  # Mitsuba raises RuntimeError for unreadable images
        raise BTFError(path, f"cannot read {what} image ({str(e).splitlines()[0]})") from None
    return bmp, np


def from_images(height=None, albedo=None, *, height_scale: float = 0.05, layer: Layer | None = None,
                albedo_value: float = 0.5, name: str | None = None) -> Material:
    """A material from a user's height map and/or albedo image.

    Parameters
    ----------
    height : path or None
        Grey (or RGB: luminance is used) image; its values in [0, 1] (raw, no
        gamma) times ``height_scale`` are heights in tile widths.  The image
        covers the unit tile and repeats; it should tile seamlessly.  ``None``:
        flat.
    albedo : path or None
        RGB image (8-bit images are sRGB-decoded, EXR is linear), values must
        lie in [0, 1].  ``None``: uniform ``albedo_value``.
    height_scale : float
        Height of a white texel, in tile widths.
    layer : Layer
        BSDF of the surface (default Lambertian).

    Example
    -------
    >>> import tempfile, os, numpy as np, mitsuba as mi
    >>> p = os.path.join(tempfile.mkdtemp(), "h.exr")
    >>> mi.Bitmap(np.full((4, 4, 1), 0.5, np.float32)).write(p)
    >>> round(float(from_images(height=p, height_scale=0.1).height_map(4).array[0]), 6)
    0.05
    """
    if not (math.isfinite(height_scale) and abs(height_scale) <= 1.0):
        raise BTFError(height, f"height scale {height_scale} must lie in [-1, 1] tile widths")
    htex = flat_height
    atex = flat_albedo
    if height is not None:
        bmp, np = _read_image(height, "height")
        import mitsuba as mi
        bmp.set_srgb_gamma(False)
        a = np.array(bmp.convert(mi.Bitmap.PixelFormat.Y, mi.Struct.Type.Float32, False),
                     dtype=np.float32)
        a = a.reshape(a.shape[0], a.shape[1])
        if not np.all(np.isfinite(a)):
            raise BTFError(height, "height image holds NaN or Inf values")
        htex = C.from_numpy(a)
    if albedo is not None:
        bmp, np = _read_image(albedo, "albedo")
        import mitsuba as mi
        a = np.array(bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, False),
                     dtype=np.float32)
        if not np.all(np.isfinite(a)):
            raise BTFError(albedo, "albedo image holds NaN or Inf values")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0.0 or hi > 1.0:
            raise BTFError(albedo, f"albedo values span [{lo:g}, {hi:g}]; an albedo must lie "
                                   f"in [0, 1] (more would create energy)")
        atex = C.from_numpy(a.reshape(a.shape[0], a.shape[1], 3))
    if name is None:
        src = height if height is not None else albedo
        name = os.path.splitext(os.path.basename(os.fspath(src)))[0] if src is not None else "flat"
    return Material(name=name, height=htex, albedo=atex, layer=layer or Layer("diffuse"),
                    params={"albedo": float(albedo_value)}, height_scale=float(height_scale),
                    description="user height map / albedo image")
