"""The built-in materials: each one's procedural height field, albedo, layer and parameters.

:data:`BUILTIN` maps a name to its ``height(u, v, params)`` and
``albedo(u, v, params)`` functions (:mod:`encoder.synth.patterns`), its
layer (keywords of :class:`encoder.synth.materials.Layer`), default
parameters and description; :func:`encoder.synth.materials.material` makes
the :class:`~encoder.synth.materials.Material`.

>>> sorted(BUILTIN["pebbles"]["params"])
['cells', 'depth', 'jitter', 'mortar', 'seed']
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C

from .patterns import cells, frac, mix, rand, smoothstep, waves

__all__ = ["BUILTIN"]


def corduroy_height(u, v, p):
    s = frac(u * p["wales"])
    ridge = dr.sqrt(dr.maximum(dr.sin(math.pi * s), 0.0))
    pile = p["pile"] * dr.cos(2.0 * math.pi * p["pile_freq"] * v) * ridge
    return p["depth"] * ridge + pile


def corduroy_albedo(u, v, p):
    s = frac(u * p["wales"])
    top = dr.sin(math.pi * s)
    fleck = 0.06 * waves(v, 5, 20, 60, p["seed"]) + 0.04 * waves(u, 4, 30, 80, p["seed"] + 1)
    t = dr.clip(0.5 * top + fleck + 0.3, 0.0, 1.0)
    return (mix(0.22, 0.42, t), mix(0.05, 0.11, t), mix(0.06, 0.12, t))


def leather_height(u, v, p):
    f1, f2, _, _, _ = cells(u, v, p["cells"], p["seed"])
    crease = smoothstep(0.0, p["crease_width"], f2 - f1)
    grain = (waves(u + 0.37 * v, 6, 9, 31, p["seed"] + 3)
             * waves(v - 0.21 * u, 6, 9, 31, p["seed"] + 4))
    return p["depth"] * (crease * (1.0 - 0.35 * (f1 * p["cells"]) ** 2)) + p["grain"] * grain


def leather_albedo(u, v, p):
    f1, f2, cid, _, _ = cells(u, v, p["cells"], p["seed"])
    tone = 0.85 + 0.3 * rand(p["seed"], cid, 5)
    crease = smoothstep(0.0, p["crease_width"], f2 - f1)
    t = tone * (0.55 + 0.45 * crease)
    return (0.36 * t, 0.20 * t, 0.10 * t)


def brushed_height(u, v, p):
    brush = p["brush"] * waves(v, 24, 40, 160, p["seed"])
    n = p["grooves"]
    a = frac((u + v) * n)
    b = frac((u - v) * n)
    da = dr.minimum(a, 1.0 - a) / (n * math.sqrt(2.0))
    db = dr.minimum(b, 1.0 - b) / (n * math.sqrt(2.0))
    d = dr.minimum(da, db)
    groove = dr.maximum(1.0 - d / p["groove_width"], 0.0)
    return brush - p["groove_depth"] * groove


def brushed_albedo(u, v, p):
    n = p["grooves"]
    a = frac((u + v) * n)
    b = frac((u - v) * n)
    d = dr.minimum(dr.minimum(a, 1.0 - a), dr.minimum(b, 1.0 - b)) / (n * math.sqrt(2.0))
    inside = 1.0 - smoothstep(0.0, p["groove_width"], d)
    streak = 0.04 * waves(v, 12, 30, 200, p["seed"] + 9)
    t = 0.92 + streak - 0.35 * inside
    return (t, t, t * 0.98)


def pebble_height(u, v, p):
    f1, f2, cid, _, _ = cells(u, v, p["cells"], p["seed"], jitter=p["jitter"])
    # a pebble fills its cell up to a gap of mortar: radius from the cell border
    r = (f1 + f2) * 0.5
    edge = (f2 - f1) * 0.5  # distance to the Voronoi border
    scale = 0.75 + 0.5 * rand(p["seed"], cid, 3)
    inside = dr.maximum(edge - p["mortar"], 0.0) / dr.maximum(r, 1e-6)
    dome = dr.sqrt(dr.maximum(1.0 - (1.0 - dr.minimum(inside * 2.5, 1.0)) ** 2, 0.0))
    return p["depth"] * scale * dome


def pebble_albedo(u, v, p):
    f1, f2, cid, _, _ = cells(u, v, p["cells"], p["seed"], jitter=p["jitter"])
    edge = (f2 - f1) * 0.5
    k = rand(p["seed"], cid, 11)
    j = rand(p["seed"], cid, 12)
    # palette: grey basalt, ochre, brick red, white quartz
    r = dr.select(k < 0.3, 0.25, dr.select(k < 0.55, 0.62, dr.select(k < 0.8, 0.55, 0.85)))
    g = dr.select(k < 0.3, 0.25, dr.select(k < 0.55, 0.45, dr.select(k < 0.8, 0.22, 0.82)))
    b = dr.select(k < 0.3, 0.27, dr.select(k < 0.55, 0.22, dr.select(k < 0.8, 0.16, 0.78)))
    shade = 0.8 + 0.4 * j
    mortar = edge < p["mortar"]
    return (dr.select(mortar, 0.7, r * shade), dr.select(mortar, 0.68, g * shade),
            dr.select(mortar, 0.63, b * shade))


def tile_coords(u, v, p):
    n = p["tiles"]
    gx, gy = frac(u * n), frac(v * n)
    edge = dr.minimum(dr.minimum(gx, 1.0 - gx), dr.minimum(gy, 1.0 - gy)) / n
    cid = C.UInt32(dr.floor(v * n) * n + dr.floor(u * n))
    return edge, cid


def tiles_height(u, v, p):
    edge, cid = tile_coords(u, v, p)
    inside = dr.maximum(edge - p["grout"], 0.0)
    bevel = dr.minimum(inside / p["bevel"], 1.0)
    # a slightly domed glaze with a rounded bevel; per-tile height jitter
    dome = dr.sqrt(1.0 - (1.0 - bevel) ** 2)
    wobble = p["ripple"] * waves(u + 0.5 * v, 5, 6, 18, p["seed"])
    tilt = 1.0 + 0.3 * (rand(p["seed"], cid, 3) - 0.5)
    return dr.select(edge < p["grout"], 0.0, p["depth"] * tilt * dome + wobble * bevel)


def tiles_albedo(u, v, p):
    edge, cid = tile_coords(u, v, p)
    k = rand(p["seed"], cid, 11)
    j = 0.85 + 0.3 * rand(p["seed"], cid, 12)
    # palette: cobalt, teal, ivory, oxblood
    r = dr.select(k < 0.25, 0.08, dr.select(k < 0.5, 0.10, dr.select(k < 0.75, 0.80, 0.45)))
    g = dr.select(k < 0.25, 0.16, dr.select(k < 0.5, 0.42, dr.select(k < 0.75, 0.74, 0.08)))
    b = dr.select(k < 0.25, 0.55, dr.select(k < 0.5, 0.40, dr.select(k < 0.75, 0.60, 0.10)))
    grout = edge < p["grout"]
    return (dr.select(grout, 0.55, r * j), dr.select(grout, 0.53, g * j),
            dr.select(grout, 0.50, b * j))


def flat_height(u, v, p):
    return dr.zeros(C.Float, dr.width(u))


def flat_albedo(u, v, p):
    a = p["albedo"]
    return (a, a, a)


BUILTIN = {
    "corduroy": dict(
        height=corduroy_height, albedo=corduroy_albedo, layer=dict(kind="diffuse"),
        params={"wales": 6, "depth": 0.07, "pile": 0.004, "pile_freq": 48, "seed": 1},
        description="ridged corduroy-like fabric: wales along v, deep valleys (parallax)"),
    "leather": dict(
        height=leather_height, albedo=leather_albedo,
        layer=dict(kind="roughplastic", alpha=0.35, int_ior=1.5),
        params={"cells": 5, "depth": 0.025, "crease_width": 0.04, "grain": 0.002, "seed": 2},
        description="embossed leather: soft domed grain cells between creases, mild gloss"),
    "brushed_metal": dict(
        height=brushed_height, albedo=brushed_albedo,
        layer=dict(kind="roughconductor", alpha=0.2, alpha_u=0.06, alpha_v=0.3, conductor="Al"),
        params={"brush": 0.0015, "grooves": 2, "groove_depth": 0.05, "groove_width": 0.05,
                "seed": 3},
        description="brushed aluminium (anisotropic highlight) with engraved V-grooves"),
    "pebbles": dict(
        height=pebble_height, albedo=pebble_albedo,
        layer=dict(kind="roughplastic", alpha=0.25, int_ior=1.5),
        params={"cells": 5, "depth": 0.1, "mortar": 0.012, "jitter": 0.7, "seed": 4},
        description="pebble mosaic: domed stones of varied colour in mortar (deep shadows)"),
    "glazed_tiles": dict(
        height=tiles_height, albedo=tiles_albedo,
        layer=dict(kind="roughplastic", alpha=0.07, int_ior=1.55),
        params={"tiles": 4, "depth": 0.02, "grout": 0.012, "bevel": 0.02, "ripple": 0.002,
                "seed": 5},
        description="glossy glazed ceramic tiles with bevelled edges in grout (sharp highlight)"),
    "flat": dict(
        height=flat_height, albedo=flat_albedo, layer=dict(kind="diffuse"),
        params={"albedo": 0.5},
        description="flat grey Lambertian tile (reference for tests)"),
}
