"""Periodic height field -> displaced, tiled Mitsuba mesh.

The measured sample is the unit tile [0, 1]^2 of a height field that repeats
with period 1 in x and y.  :func:`build_mesh` turns a ``[R, R]`` lattice of
heights (row ``j`` at y = j / R, column ``i`` at x = i / R, see
:meth:`~encoder.synth.materials.Material.height_map`) into one triangle mesh
covering the centre tile and its ``tiles`` rings of neighbours
([-tiles, 1 + tiles]^2), built with ``mi.Mesh`` straight from Dr.Jit arrays.

Texture coordinates equal world (x, y), so a ``bitmap`` with the default
``repeat`` wrap mode shows the same albedo on every copy, and Mitsuba's
tangent ``dp_du`` points along +x (the u axis of the BTF direction frame).
Triangles are flat-shaded (no vertex normals): the shading normal is the
geometric one, so shadowing, masking and reciprocity stay exact.

The measurement (:mod:`encoder.synth.measure`) wraps ray origins back into
the centre tile and lets a ray segment travel at most one tile sideways, so
one ring of neighbours (``tiles=1``) suffices for any direction.

Requires the Mitsuba variant to be set (:func:`encoder.synth.measure.variant_scope`).

Example
-------
>>> import mitsuba as mi
>>> from encoder.synth.materials import material
>>> from encoder.synth.measure import variant_scope
>>> with variant_scope():
...     mesh = build_mesh(material("corduroy").height_map(8))
...     int(mesh.face_count()), int(mesh.vertex_count())
(1152, 625)
"""

from __future__ import annotations

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.errors import BTFError

__all__ = ["build_mesh", "height_range"]


def height_range(height) -> tuple:
    """(min, max) of a height tensor, as Python floats."""
    a = height.array
    return _item(dr.min(a)), _item(dr.max(a))


def _item(r) -> float:
    """A reduction's result as a Python float (a 1-lane array on JIT backends)."""
    return float(r) if isinstance(r, (int, float)) else float(r[0])


def _to_variant_float(values):
    """A compute-backend Float as the active Mitsuba variant's Float array."""
    import mitsuba as mi
    try:
        return mi.Float(values)
    except TypeError:
        # scalar variants: mesh buffers are drjit.scalar.ArrayXf
        arr = dr.scalar.ArrayXf
        return arr(C.to_numpy(C.TensorXf(values, shape=(dr.width(values),))))


def _to_variant_uint(values):
    import mitsuba as mi
    try:
        return mi.UInt32(values)
    except TypeError:
        return dr.scalar.ArrayXu(C.to_numpy(C.TensorXf(C.Float(values), shape=(dr.width(values),)),
                                            dtype="uint32"))


def build_mesh(height, *, tiles: int = 1, bsdf=None, name: str = "heightfield"):
    """Build the tiled, displaced mesh of a periodic height lattice.

    Parameters
    ----------
    height : TensorXf [R, R] (or [Ry, Rx])
        Heights at the lattice points; the lattice is periodic.
    tiles : int
        Rings of neighbouring tiles around the centre one (>= 1).
    bsdf : mi.BSDF or None
        The surface's BSDF (Mitsuba's default diffuse when ``None``).

    Returns
    -------
    mi.Mesh
        ``(K*Rx + 1) * (K*Ry + 1)`` vertices and ``2 K^2 Rx Ry`` triangles,
        ``K = 2 * tiles + 1``; triangles wind counter-clockwise seen from +z
        (normals point up).
    """
    import mitsuba as mi
    if len(height.shape) != 2:
        raise BTFError(None, f"height lattice must be 2-D, got shape {tuple(height.shape)}")
    ry, rx = int(height.shape[0]), int(height.shape[1])
    if rx < 2 or ry < 2:
        raise BTFError(None, f"height lattice {rx} x {ry} is too small (at least 2 x 2)")
    tiles = int(tiles)
    if tiles < 1:
        raise BTFError(None, f"tiles={tiles}: at least one ring of neighbours is needed")
    k = 2 * tiles + 1
    nx, ny = k * rx + 1, k * ry + 1
    nv = nx * ny
    idx = dr.arange(C.UInt32, nv)
    i = idx % nx
    j = idx // nx
    x = C.Float(i) / rx - tiles
    y = C.Float(j) / ry - tiles
    z = dr.gather(C.Float, height.array, (j % ry) * rx + (i % rx))
    pos = dr.zeros(C.Float, 3 * nv)
    uv = dr.zeros(C.Float, 2 * nv)
    dr.scatter(pos, x, 3 * idx)
    dr.scatter(pos, y, 3 * idx + 1)
    dr.scatter(pos, z, 3 * idx + 2)
    dr.scatter(uv, x, 2 * idx)
    dr.scatter(uv, y, 2 * idx + 1)

    nq = (nx - 1) * (ny - 1)
    q = dr.arange(C.UInt32, nq)
    qi = q % (nx - 1)
    qj = q // (nx - 1)
    v00 = qj * nx + qi
    v10 = v00 + 1
    v01 = v00 + nx
    v11 = v01 + 1
    faces = dr.zeros(C.UInt32, 6 * nq)
    for slot, v in enumerate((v00, v10, v11, v00, v11, v01)):
        dr.scatter(faces, v, 6 * q + slot)
    dr.eval(pos, uv, faces)

    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    mesh = mi.Mesh(name, nv, 2 * nq, props=props, has_vertex_normals=False,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = _to_variant_float(pos)
    params["vertex_texcoords"] = _to_variant_float(uv)
    params["faces"] = _to_variant_uint(faces)
    params.update()
    return mesh
