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
        u, v = _lattice(res, res, 0.0)
        if callable(self.height):
            h = self.height(u, v, self.params)
        else:
            h = _sample(self.height, u, v, 1)[0]
        h = C.Float(h) * float(self.height_scale)
        t = C.TensorXf(h, shape=(res, res))
        if not C.all_finite(t):
            raise BTFError(None, f"material {self.name!r}: height field holds NaN or Inf")
        return t

    def albedo_map(self, res: int) -> "C.TensorXf":
        """Albedo at the centres of a ``res x res`` texture: tensor ``[res, res, 3]``."""
        if not callable(self.albedo):
            return self.albedo
        u, v = _lattice(res, res, 0.5)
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


# -- helpers -------------------------------------------------------------------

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


def _lattice(rows: int, cols: int, offset: float):
    """u, v of a rows x cols lattice (row-major, v along rows), as Floats."""
    k = dr.arange(C.UInt32, rows * cols)
    i = k % cols
    j = k // cols
    return (C.Float(i) + offset) / cols, (C.Float(j) + offset) / rows


def _sample(tensor, u, v, channels: int):
    """Bilinear, periodic lookup of a [rows, cols(, channels)] tensor at (u, v)."""
    rows, cols = tensor.shape[0], tensor.shape[1]
    flat = tensor.array
    x = u * cols
    y = v * rows
    x0f = dr.floor(x)
    y0f = dr.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = C.Int32(x0f)
    y0 = C.Int32(y0f)

    def wrap(a, n):
        return C.UInt32(((a % n) + n) % n)

    xa, xb = wrap(x0, cols), wrap(x0 + 1, cols)
    ya, yb = wrap(y0, rows), wrap(y0 + 1, rows)
    out = []
    for c in range(channels):
        def g(yy, xx):
            return dr.gather(C.Float, flat, (yy * cols + xx) * channels + c)
        out.append((g(ya, xa) * (1 - fx) + g(ya, xb) * fx) * (1 - fy)
                   + (g(yb, xa) * (1 - fx) + g(yb, xb) * fx) * fy)
    return out


def _hash(x):
    """32-bit integer hash (lowbias32) of UInt32 arrays."""
    x = C.UInt32(x)
    x ^= x >> 16
    x *= 0x7FEB352D
    x ^= x >> 15
    x *= 0x846CA68B
    x ^= x >> 16
    return x


def _rand(*keys):
    """Deterministic uniform [0, 1) Floats from integer keys (arrays or ints)."""
    h = C.UInt32(0x9E3779B9)
    for k in keys:
        h = _hash(h ^ C.UInt32(k))
    return C.Float(h >> 8) * (1.0 / (1 << 24))


def _rand_scalar(*keys) -> float:
    """:func:`_rand` for Python ints (same hash), returning a Python float."""
    def h32(x):
        x &= 0xFFFFFFFF
        x ^= x >> 16
        x = (x * 0x7FEB352D) & 0xFFFFFFFF
        x ^= x >> 15
        x = (x * 0x846CA68B) & 0xFFFFFFFF
        x ^= x >> 16
        return x
    h = 0x9E3779B9
    for k in keys:
        h = h32(h ^ (int(k) & 0xFFFFFFFF))
    return (h >> 8) / float(1 << 24)


def _frac(x):
    return x - dr.floor(x)


def _cells(u, v, n: int, seed: int, jitter: float = 0.8):
    """Periodic jittered-grid Voronoi on an n x n lattice.

    Returns (F1, F2, cell_id, dx, dy): nearest and second-nearest feature
    distances (in tile widths), the nearest cell's index (cy * n + cx) and the
    offset from the nearest feature point.
    """
    gx = u * n
    gy = v * n
    cx = dr.floor(gx)
    cy = dr.floor(gy)
    big = C.Float(1e9)
    f1 = dr.zeros(C.Float, dr.width(u)) + big
    f2 = dr.zeros(C.Float, dr.width(u)) + big
    cid = dr.zeros(C.UInt32, dr.width(u))
    ddx = dr.zeros(C.Float, dr.width(u))
    ddy = dr.zeros(C.Float, dr.width(u))
    for oy in (-1, 0, 1):
        for ox in (-1, 0, 1):
            nx = cx + ox
            ny = cy + oy
            wx = C.UInt32(nx - dr.floor(nx / n) * n)
            wy = C.UInt32(ny - dr.floor(ny / n) * n)
            px = nx + 0.5 + jitter * (_rand(seed, wx, wy, 1) - 0.5)
            py = ny + 0.5 + jitter * (_rand(seed, wx, wy, 2) - 0.5)
            dx = (gx - px) / n
            dy = (gy - py) / n
            d = dr.sqrt(dx * dx + dy * dy)
            nearer = d < f1
            f2 = dr.select(nearer, f1, dr.minimum(f2, d))
            f1 = dr.select(nearer, d, f1)
            cid = dr.select(nearer, wy * n + wx, cid)
            ddx = dr.select(nearer, dx, ddx)
            ddy = dr.select(nearer, dy, ddy)
    return f1, f2, cid, ddx, ddy


def _waves(coord, count: int, fmin: int, fmax: int, seed: int):
    """Sum of ``count`` periodic cosines with integer frequencies in [fmin, fmax]
    and 1/f amplitudes; normalised to a peak of about 1."""
    acc = dr.zeros(C.Float, dr.width(coord))
    norm = 0.0
    for k in range(count):
        f = fmin + int(_rand_scalar(seed, k, 7) * (fmax - fmin + 1))
        ph = _rand_scalar(seed, k, 8) * 2.0 * math.pi
        a = 1.0 / f
        acc += a * dr.cos(2.0 * math.pi * f * coord + ph)
        norm += a
    return acc / norm


def _smoothstep(e0, e1, x):
    t = dr.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _mix(a, b, t):
    return a + (b - a) * t


# -- built-in materials ----------------------------------------------------------

def _corduroy_height(u, v, p):
    s = _frac(u * p["wales"])
    ridge = dr.sqrt(dr.maximum(dr.sin(math.pi * s), 0.0))
    pile = p["pile"] * dr.cos(2.0 * math.pi * p["pile_freq"] * v) * ridge
    return p["depth"] * ridge + pile


def _corduroy_albedo(u, v, p):
    s = _frac(u * p["wales"])
    top = dr.sin(math.pi * s)
    fleck = 0.06 * _waves(v, 5, 20, 60, p["seed"]) + 0.04 * _waves(u, 4, 30, 80, p["seed"] + 1)
    t = dr.clip(0.5 * top + fleck + 0.3, 0.0, 1.0)
    return (_mix(0.22, 0.42, t), _mix(0.05, 0.11, t), _mix(0.06, 0.12, t))


def _leather_height(u, v, p):
    f1, f2, _, _, _ = _cells(u, v, p["cells"], p["seed"])
    crease = _smoothstep(0.0, p["crease_width"], f2 - f1)
    grain = (_waves(u + 0.37 * v, 6, 9, 31, p["seed"] + 3)
             * _waves(v - 0.21 * u, 6, 9, 31, p["seed"] + 4))
    return p["depth"] * (crease * (1.0 - 0.35 * (f1 * p["cells"]) ** 2)) + p["grain"] * grain


def _leather_albedo(u, v, p):
    f1, f2, cid, _, _ = _cells(u, v, p["cells"], p["seed"])
    tone = 0.85 + 0.3 * _rand(p["seed"], cid, 5)
    crease = _smoothstep(0.0, p["crease_width"], f2 - f1)
    t = tone * (0.55 + 0.45 * crease)
    return (0.36 * t, 0.20 * t, 0.10 * t)


def _brushed_height(u, v, p):
    brush = p["brush"] * _waves(v, 24, 40, 160, p["seed"])
    n = p["grooves"]
    a = _frac((u + v) * n)
    b = _frac((u - v) * n)
    da = dr.minimum(a, 1.0 - a) / (n * math.sqrt(2.0))
    db = dr.minimum(b, 1.0 - b) / (n * math.sqrt(2.0))
    d = dr.minimum(da, db)
    groove = dr.maximum(1.0 - d / p["groove_width"], 0.0)
    return brush - p["groove_depth"] * groove


def _brushed_albedo(u, v, p):
    n = p["grooves"]
    a = _frac((u + v) * n)
    b = _frac((u - v) * n)
    d = dr.minimum(dr.minimum(a, 1.0 - a), dr.minimum(b, 1.0 - b)) / (n * math.sqrt(2.0))
    inside = 1.0 - _smoothstep(0.0, p["groove_width"], d)
    streak = 0.04 * _waves(v, 12, 30, 200, p["seed"] + 9)
    t = 0.92 + streak - 0.35 * inside
    return (t, t, t * 0.98)


def _pebble_height(u, v, p):
    f1, f2, cid, _, _ = _cells(u, v, p["cells"], p["seed"], jitter=p["jitter"])
    # a pebble fills its cell up to a gap of mortar: radius from the cell border
    r = (f1 + f2) * 0.5
    edge = (f2 - f1) * 0.5  # distance to the Voronoi border
    scale = 0.75 + 0.5 * _rand(p["seed"], cid, 3)
    inside = dr.maximum(edge - p["mortar"], 0.0) / dr.maximum(r, 1e-6)
    dome = dr.sqrt(dr.maximum(1.0 - (1.0 - dr.minimum(inside * 2.5, 1.0)) ** 2, 0.0))
    return p["depth"] * scale * dome


def _pebble_albedo(u, v, p):
    f1, f2, cid, _, _ = _cells(u, v, p["cells"], p["seed"], jitter=p["jitter"])
    edge = (f2 - f1) * 0.5
    k = _rand(p["seed"], cid, 11)
    j = _rand(p["seed"], cid, 12)
    # palette: grey basalt, ochre, brick red, white quartz
    r = dr.select(k < 0.3, 0.25, dr.select(k < 0.55, 0.62, dr.select(k < 0.8, 0.55, 0.85)))
    g = dr.select(k < 0.3, 0.25, dr.select(k < 0.55, 0.45, dr.select(k < 0.8, 0.22, 0.82)))
    b = dr.select(k < 0.3, 0.27, dr.select(k < 0.55, 0.22, dr.select(k < 0.8, 0.16, 0.78)))
    shade = 0.8 + 0.4 * j
    mortar = edge < p["mortar"]
    return (dr.select(mortar, 0.7, r * shade), dr.select(mortar, 0.68, g * shade),
            dr.select(mortar, 0.63, b * shade))


def _tile_coords(u, v, p):
    n = p["tiles"]
    gx, gy = _frac(u * n), _frac(v * n)
    edge = dr.minimum(dr.minimum(gx, 1.0 - gx), dr.minimum(gy, 1.0 - gy)) / n
    cid = C.UInt32(dr.floor(v * n) * n + dr.floor(u * n))
    return edge, cid


def _tiles_height(u, v, p):
    edge, cid = _tile_coords(u, v, p)
    inside = dr.maximum(edge - p["grout"], 0.0)
    bevel = dr.minimum(inside / p["bevel"], 1.0)
    # a slightly domed glaze with a rounded bevel; per-tile height jitter
    dome = dr.sqrt(1.0 - (1.0 - bevel) ** 2)
    wobble = p["ripple"] * _waves(u + 0.5 * v, 5, 6, 18, p["seed"])
    tilt = 1.0 + 0.3 * (_rand(p["seed"], cid, 3) - 0.5)
    return dr.select(edge < p["grout"], 0.0, p["depth"] * tilt * dome + wobble * bevel)


def _tiles_albedo(u, v, p):
    edge, cid = _tile_coords(u, v, p)
    k = _rand(p["seed"], cid, 11)
    j = 0.85 + 0.3 * _rand(p["seed"], cid, 12)
    # palette: cobalt, teal, ivory, oxblood
    r = dr.select(k < 0.25, 0.08, dr.select(k < 0.5, 0.10, dr.select(k < 0.75, 0.80, 0.45)))
    g = dr.select(k < 0.25, 0.16, dr.select(k < 0.5, 0.42, dr.select(k < 0.75, 0.74, 0.08)))
    b = dr.select(k < 0.25, 0.55, dr.select(k < 0.5, 0.40, dr.select(k < 0.75, 0.60, 0.10)))
    grout = edge < p["grout"]
    return (dr.select(grout, 0.55, r * j), dr.select(grout, 0.53, g * j),
            dr.select(grout, 0.50, b * j))


def _flat_height(u, v, p):
    return dr.zeros(C.Float, dr.width(u))


def _flat_albedo(u, v, p):
    a = p["albedo"]
    return (a, a, a)


_BUILTIN = {
    "corduroy": dict(
        height=_corduroy_height, albedo=_corduroy_albedo, layer=Layer("diffuse"),
        params={"wales": 6, "depth": 0.07, "pile": 0.004, "pile_freq": 48, "seed": 1},
        description="ridged corduroy-like fabric: wales along v, deep valleys (parallax)"),
    "leather": dict(
        height=_leather_height, albedo=_leather_albedo,
        layer=Layer("roughplastic", alpha=0.35, int_ior=1.5),
        params={"cells": 5, "depth": 0.025, "crease_width": 0.04, "grain": 0.002, "seed": 2},
        description="embossed leather: soft domed grain cells between creases, mild gloss"),
    "brushed_metal": dict(
        height=_brushed_height, albedo=_brushed_albedo,
        layer=Layer("roughconductor", alpha=0.2, alpha_u=0.06, alpha_v=0.3, conductor="Al"),
        params={"brush": 0.0015, "grooves": 2, "groove_depth": 0.05, "groove_width": 0.05,
                "seed": 3},
        description="brushed aluminium (anisotropic highlight) with engraved V-grooves"),
    "pebbles": dict(
        height=_pebble_height, albedo=_pebble_albedo,
        layer=Layer("roughplastic", alpha=0.25, int_ior=1.5),
        params={"cells": 5, "depth": 0.1, "mortar": 0.012, "jitter": 0.7, "seed": 4},
        description="pebble mosaic: domed stones of varied colour in mortar (deep shadows)"),
    "glazed_tiles": dict(
        height=_tiles_height, albedo=_tiles_albedo,
        layer=Layer("roughplastic", alpha=0.07, int_ior=1.55),
        params={"tiles": 4, "depth": 0.02, "grout": 0.012, "bevel": 0.02, "ripple": 0.002,
                "seed": 5},
        description="glossy glazed ceramic tiles with bevelled edges in grout (sharp highlight)"),
    "flat": dict(
        height=_flat_height, albedo=_flat_albedo, layer=Layer("diffuse"),
        params={"albedo": 0.5},
        description="flat grey Lambertian tile (reference for tests)"),
}

#: Names of the built-in materials.
MATERIALS = tuple(_BUILTIN)


def material(name: str, *, layer: Layer | None = None, height_scale: float | None = None,
             **params) -> Material:
    """A built-in material by name, with parameters overridden by keyword.

    Raises :class:`BTFError` for an unknown name or parameter.
    """
    if isinstance(name, Material):
        return name.with_options(layer=layer, height_scale=height_scale, **params)
    if name not in _BUILTIN:
        raise BTFError(None, f"unknown material {name!r}; built-in materials: "
                             f"{', '.join(MATERIALS)} (or pass --height/--albedo images)")
    spec = _BUILTIN[name]
    m = Material(name=name, height=spec["height"], albedo=spec["albedo"], layer=spec["layer"],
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
    htex = _flat_height
    atex = _flat_albedo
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
