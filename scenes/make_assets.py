"""Generate the scenes' assets: the draped-cloth mesh and the sky environment map.

    python scenes/make_assets.py            (writes scenes/meshes/cloth.ply and
                                             scenes/textures/sky.exr)

Both are small and committed; this script is how they were made, so anyone can
regenerate or change them.

* ``cloth.ply`` -- a square sheet (64 x 64 quads, uv = sheet coordinates)
  draped over a sphere of radius 0.5 on a ground plane: inside the sphere's
  silhouette it follows the sphere, outside it sags to the ground in radial
  folds whose amplitude grows with the distance from the sphere;
* ``sky.exr`` -- a 128 x 64 lat-long sky: a blue-to-white gradient, a warm
  ground colour below the horizon, and no sun (the scenes add a directional
  sun, so the strong highlight is sampled as a light, not found by chance).
"""

from __future__ import annotations

import math
import os
import sys

import drjit as dr
import mitsuba as mi

HERE = os.path.dirname(os.path.abspath(__file__))


def cloth_mesh(n: int = 64, size: float = 2.4, radius: float = 0.5, folds: int = 9):
    """The draped sheet as a Mitsuba mesh (positions, normals, uv)."""
    m = n + 1
    i = dr.arange(mi.UInt32, m * m)
    s = mi.Float(i % m) / n
    t = mi.Float(i // m) / n
    x = (s - 0.5) * size
    y = (t - 0.5) * size
    r = dr.sqrt(x * x + y * y)
    ang = dr.atan2(y, x)
    # over the sphere (centre at height radius): follow the cap; beyond: sag with folds
    r0 = radius * 0.85
    cap = dr.sqrt(dr.maximum(radius * radius - r * r, 0.0)) + radius
    z_edge = math.sqrt(radius * radius - r0 * r0) + radius
    d = dr.maximum(r - r0, 0.0)
    sag = (z_edge - 0.02) * dr.exp(-2.5 * d) + 0.02
    fold = 0.08 * dr.minimum(d * 2.0, 1.0) * dr.sin(folds * ang)
    z = dr.maximum(dr.select(r < r0, cap, sag + fold), 0.01)
    # radial displacement with the folds, so the sheet drapes rather than stretches
    shrink = 1.0 - 0.25 * dr.minimum(d, 1.0)
    x, y = x * shrink, y * shrink
    q = dr.arange(mi.UInt32, n * n)
    a = (q // n) * m + q % n
    f1 = mi.Vector3u(a, a + 1, a + m + 1)
    f2 = mi.Vector3u(a, a + m + 1, a + m)
    faces = dr.zeros(mi.UInt32, 6 * n * n)
    k = dr.arange(mi.UInt32, n * n)
    for j, comp in enumerate((f1.x, f1.y, f1.z, f2.x, f2.y, f2.z)):
        dr.scatter(faces, comp, 6 * k + j)
    mesh = mi.Mesh("cloth", m * m, 2 * n * n, has_vertex_normals=True, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(x, y, z))
    params["vertex_texcoords"] = dr.ravel(mi.Point2f(s, t))
    params["faces"] = faces
    params.update()
    mesh.recompute_vertex_normals()
    return mesh


def sky(width: int = 128, height: int = 64):
    """Lat-long sky radiance as a [height, width, 3] tensor."""
    i = dr.arange(mi.UInt32, width * height)
    row = mi.Float(i // width)
    elev = (0.5 - (row + 0.5) / height) * math.pi      # +pi/2 at the top row
    h = dr.maximum(dr.sin(elev), 0.0)
    top = mi.Color3f(0.25, 0.45, 0.9)
    hor = mi.Color3f(0.95, 0.95, 1.0)
    ground = mi.Color3f(0.35, 0.3, 0.25)
    c = dr.select(elev > 0, dr.lerp(hor, top, dr.sqrt(h)), ground)
    return mi.TensorXf(dr.ravel(c), shape=(height, width, 3))


def main():
    mi.set_variant("llvm_ad_rgb" if dr.has_backend(dr.JitBackend.LLVM) else "scalar_rgb")
    if not dr.is_jit_v(mi.Float):
        sys.exit("make_assets.py needs a JIT variant (llvm_ad_rgb)")
    os.makedirs(os.path.join(HERE, "meshes"), exist_ok=True)
    os.makedirs(os.path.join(HERE, "textures"), exist_ok=True)
    cloth_mesh().write_ply(os.path.join(HERE, "meshes", "cloth.ply"))
    mi.Bitmap(sky()).write(os.path.join(HERE, "textures", "sky.exr"))
    print("wrote scenes/meshes/cloth.ply and scenes/textures/sky.exr")


if __name__ == "__main__":
    main()
