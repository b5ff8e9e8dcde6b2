"""The virtual gonioreflectometer: measure a micro-geometry sample into BTF views.

For a view direction ``v`` and a light direction ``l`` (unit vectors of the
tile frame, +z up), texel ``(x, y)`` of the measured image is the radiance
leaving along ``v`` from the ray through the **reference plane** point
``((x + a) / W, (y + b) / H, 0)`` (``a, b`` uniform in [0, 1): a box filter
over the texel), under a distant light from ``l`` of **unit irradiance
measured perpendicular to the light**.  Row ``y`` runs along +y (Mitsuba's
texture v axis), column ``x`` along +x.

Each value is estimated by path tracing with next-event estimation to the
light: at every surface vertex the light contributes ``BSDF.eval(wi, l)``
(Mitsuba's BSDF x cos(theta_l)) if the shadow ray toward ``l`` escapes; the
path continues by BSDF sampling for ``depth`` scattering events in all
(``depth=1``: direct light, with shadows and masking; each more adds one
inter-reflection).  The surface is periodic: ray origins are wrapped into the
centre tile, a ray segment travels at most one tile sideways (the mesh holds
one ring of neighbours), and a ray escapes once it rises above the highest
point of the height field.

Vectorised: in the LLVM variant one call of :meth:`Measurement.view` runs
one Dr.Jit megakernel over all lights x texels x samples of a view (chunked
at ``max_lanes``); the kernel is compiled once and reused for every view
(directions and seeds enter as opaque values).  Without LLVM the same code
runs in ``scalar_rgb``, one lane at a time: correct, and very slow.

Global state: Mitsuba's variant is process-wide.  Every function here that
touches Mitsuba sets it through :func:`variant_scope`, which restores the
caller's variant on return, so callers need not care.

Example
-------
>>> from encoder.synth.materials import material
>>> m = Measurement(material("flat", albedo=0.6), size=4, spp=1, depth=1)
>>> t = m.view((0.0, 0.0, 1.0), [(0.0, 0.0, 1.0)], seed_key=0)
>>> t.shape, round(float(t.array[0]) * 3.14159265, 4)
((1, 4, 4, 3), 0.6)
"""

from __future__ import annotations

import contextlib
import math
import os

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.errors import BTFError

from .heightfield import build_mesh, height_range

__all__ = ["Measurement", "default_variant", "variant_scope"]

#: Most tile-crossing steps a ray takes before it is given up (near-horizontal rays).
MAX_STEPS = 24
#: Slack above / below the height field's range (tile widths).
SLAB_MARGIN = 1e-3


def default_variant() -> str:
    """``llvm_ad_rgb`` when Dr.Jit has its LLVM backend, else ``scalar_rgb``.

    ``PWT_SYNTH_VARIANT`` overrides (e.g. to test the scalar fallback).
    """
    import mitsuba as mi
    want = os.environ.get("PWT_SYNTH_VARIANT", "").strip()
    if want:
        if want not in mi.variants():
            raise BTFError(None, f"PWT_SYNTH_VARIANT={want!r} is not a Mitsuba variant "
                                 f"of this build ({', '.join(mi.variants())})")
        return want
    if dr.has_backend(dr.JitBackend.LLVM) and "llvm_ad_rgb" in mi.variants():
        return "llvm_ad_rgb"
    return "scalar_rgb"


@contextlib.contextmanager
def variant_scope(variant: str | None = None):
    """Set Mitsuba's (global) variant for a block; the previous one is restored after."""
    import mitsuba as mi
    want = variant or default_variant()
    prev = mi.variant()
    if prev != want:
        mi.set_variant(want)
    try:
        yield want
    finally:
        if prev is not None and prev != want:
            mi.set_variant(prev)


# -- the kernel (variant generic: Dr.Jit arrays in LLVM, Python scalars in scalar_rgb) --

def _wrap(mi, o):
    """Move a point into the centre tile (the surface repeats with period 1)."""
    return mi.Point3f(o.x - dr.floor(o.x), o.y - dr.floor(o.y), o.z)


def _segment(d):
    """Ray length that moves at most one tile sideways."""
    h = dr.sqrt(d.x * d.x + d.y * d.y)
    return dr.minimum(dr.rcp(dr.maximum(h, 1e-6)), 1e4)


@dr.syntax
def _first_hit(mi, scene, o, d, zmin, zmax, active):
    """Preliminary intersection of the ray (o, d) with the periodic surface.

    Returns (pi, origin): the intersection and the wrapped origin of the
    segment that found it (``pi`` is invalid where the ray escaped).
    """
    o = _wrap(mi, o)
    tseg = _segment(d)
    pi = dr.zeros(mi.PreliminaryIntersection3f)
    o_hit = mi.Point3f(o)
    step = mi.UInt32(0)
    search = mi.Bool(active)
    while search:
        ray = mi.Ray3f(o, d)
        ray.maxt = tseg
        p = scene.ray_intersect_preliminary(ray, False, search)
        found = search & p.is_valid()
        pi = dr.select(found, p, pi)
        o_hit = dr.select(found, o, o_hit)
        z_end = o.z + tseg * d.z
        escaped = (z_end > zmax) | (z_end < zmin)
        o = _wrap(mi, o + tseg * d)
        step += 1
        search &= ~found & ~escaped & (step < MAX_STEPS)
    return pi, o_hit


@dr.syntax
def _occluded(mi, scene, o, d, zmax, active):
    """True where the shadow ray (o, d) hits the periodic surface before escaping."""
    o = _wrap(mi, o)
    tseg = _segment(d)
    occ = mi.Bool(False)
    step = mi.UInt32(0)
    search = mi.Bool(active)
    while search:
        ray = mi.Ray3f(o, d)
        ray.maxt = tseg
        hit = scene.ray_test(ray, search)
        occ |= search & hit
        escaped = o.z + tseg * d.z > zmax
        o = _wrap(mi, o + tseg * d)
        step += 1
        search &= ~hit & ~escaped & (step < MAX_STEPS)
    return occ


def _vertex(mi, scene, pi, ray, l, sampler, zmax, active):
    """Shade one path vertex: light reaching it from ``l`` and the next direction.

    Returns (contribution, weight, next origin, next direction, valid); the
    contribution and weight still need the path throughput.  Plain Python
    control flow here is only used for the scalar variant, where an invalid
    intersection has no shape to ask for a BSDF.
    """
    valid = active & pi.is_valid()
    if isinstance(valid, bool) and not valid:
        return mi.Spectrum(0.0), mi.Spectrum(0.0), ray.o, ray.d, False
    ctx = mi.BSDFContext()
    si = pi.compute_surface_interaction(ray, mi.RayFlags.All, valid)
    valid &= si.is_valid()
    bsdf = si.bsdf(ray)
    f = bsdf.eval(ctx, si, si.to_local(l), valid)
    lit = valid & (dr.max(f) > 0.0)
    occ = _occluded(mi, scene, si.spawn_ray(l).o, l, zmax, lit)
    light = dr.select(lit & ~occ, f, 0.0)
    u1 = sampler.next_float32()
    u2 = mi.Point2f(sampler.next_float32(), sampler.next_float32())
    bs, w = bsdf.sample(ctx, si, u1, u2, valid)
    d = si.to_world(bs.wo)
    valid &= (bs.pdf > 0.0) & (dr.max(w) > 0.0) & (d.z != 0.0)
    return light, w, si.spawn_ray(d).o, d, valid


@dr.syntax
def _radiance(mi, scene, px, py, v, l, sampler, depth: int, zmin, zmax):
    """Radiance toward ``v`` through reference-plane points (px, py, 0), lit from ``l``."""
    ztop = zmax
    o = mi.Point3f(px + v.x * (ztop / v.z), py + v.y * (ztop / v.z), ztop)
    d = mi.Vector3f(-v)
    throughput = mi.Spectrum(1.0)
    result = mi.Spectrum(0.0)
    bounce = mi.UInt32(0)
    active = mi.Bool(True)
    while dr.hint(active, include=[sampler]):
        pi, o_hit = _first_hit(mi, scene, o, d, zmin, zmax, active)
        light, w, o, d, ok = _vertex(mi, scene, pi, mi.Ray3f(o_hit, d), l, sampler, zmax, active)
        result += dr.select(active, throughput * light, 0.0)
        throughput *= w
        bounce += 1
        active &= ok & (bounce < depth)
    return result


# -- the measurement ---------------------------------------------------------------

def _check_dir(vec, what):
    x, y, z = (float(c) for c in vec)
    n = math.sqrt(x * x + y * y + z * z)
    if not (n > 0 and math.isfinite(n)):
        raise BTFError(None, f"{what} direction {vec} is not a finite non-zero vector")
    x, y, z = x / n, y / n, z / n
    if z < 1e-3:
        raise BTFError(None, f"{what} direction {vec} lies at or below the horizon "
                             f"(theta >= 90 degrees); a BTF measures the upper hemisphere")
    return x, y, z


class Measurement:
    """A micro-geometry sample set up in Mitsuba, ready to measure views.

    Parameters
    ----------
    material : Material
    size : int
        BTF texels per side (the tile is ``size x size`` texels).
    spp : int
        Samples (paths) per texel, per view and light; jittered over the texel.
    depth : int
        Scattering events per path (1 = direct light only).
    seed : int
        Seed of the random streams (results are a deterministic function of it).
    mesh_res : int or None
        Height lattice points per tile side; default ``max(128, 2 * size)``.
    albedo_res : int or None
        Albedo texture resolution; default ``max(256, 2 * size)``.
    variant : str or None
        Mitsuba variant (default :func:`default_variant`).
    max_lanes : int
        Most paths traced by one kernel launch (memory bound).
    """

    def __init__(self, material, *, size: int = 32, spp: int = 16, depth: int = 3,
                 seed: int = 0, mesh_res: int | None = None, albedo_res: int | None = None,
                 variant: str | None = None, max_lanes: int = 1 << 21):
        self.material = material
        self.size = int(size)
        self.spp = int(spp)
        self.depth = int(depth)
        self.seed = int(seed)
        if not 1 <= self.size <= 4096:
            raise BTFError(None, f"size={size}: texels per side must lie in [1, 4096]")
        if not 1 <= self.spp <= 1 << 16:
            raise BTFError(None, f"spp={spp} must lie in [1, 65536]")
        if not 1 <= self.depth <= 64:
            raise BTFError(None, f"depth={depth} must lie in [1, 64]")
        self.mesh_res = int(mesh_res or max(128, 2 * self.size))
        self.albedo_res = int(albedo_res or max(256, 2 * self.size))
        self.max_lanes = max(int(max_lanes), 1)
        self.variant = variant or default_variant()
        heights = material.height_map(self.mesh_res)
        zmin, zmax = height_range(heights)
        self.zmin = zmin - SLAB_MARGIN
        self.zmax = zmax + SLAB_MARGIN
        albedo = material.albedo_map(self.albedo_res)
        with variant_scope(self.variant):
            import mitsuba as mi
            tex = {"type": "bitmap", "data": self._variant_tensor(albedo), "raw": True,
                   "filter_type": "bilinear", "wrap_mode": "repeat"}
            try:
                bsdf = mi.load_dict(material.layer.bsdf_dict(tex))
            except Exception as e:  # Mitsuba reports bad plugin parameters as RuntimeError
                raise BTFError(None, f"material {material.name!r}: Mitsuba refused the layer "
                                     f"({str(e).splitlines()[-1]})") from None
            mesh = build_mesh(heights, tiles=1, bsdf=bsdf, name=material.name)
            self.scene = mi.load_dict({"type": "scene", "sample": mesh})

    def _variant_tensor(self, t):
        import mitsuba as mi
        try:
            return mi.TensorXf(t)
        except (TypeError, RuntimeError):
            return mi.TensorXf(C.to_numpy(t))

    # -- one view -------------------------------------------------------------
    def view(self, view_dir, light_dirs, *, seed_key: int = 0, progress=None):
        """Measure one view: float32 tensor ``[n_lights, size, size, 3]`` (compute backend).

        ``view_dir`` and ``light_dirs`` are unit (x, y, z) vectors; ``seed_key``
        (e.g. the view index) selects independent random streams.
        """
        v = _check_dir(view_dir, "view")
        lights = [_check_dir(l, "light") for l in light_dirs]
        with variant_scope(self.variant):
            if self.variant.startswith("scalar"):
                return self._view_scalar(v, lights, seed_key)
            return self._view_vector(v, lights, seed_key)

    def _stream_state(self, seed_key):
        s = (self.seed * 0x9E3779B97F4A7C15 + int(seed_key) * 0xBF58476D1CE4E5B9
             + 0x94D049BB133111EB)
        return s & 0xFFFFFFFFFFFFFFFF

    def _view_vector(self, v, lights, seed_key):
        import mitsuba as mi
        H = W = self.size
        spp = self.spp
        per_light = H * W * spp
        chunk = max(1, self.max_lanes // per_light)
        nl = len(lights)
        lx = mi.Float([l[0] for l in lights])
        ly = mi.Float([l[1] for l in lights])
        lz = mi.Float([l[2] for l in lights])
        vv = mi.Vector3f(dr.opaque(mi.Float, v[0]), dr.opaque(mi.Float, v[1]),
                         dr.opaque(mi.Float, v[2]))
        state = dr.opaque(mi.UInt64, self._stream_state(seed_key))
        zmin = dr.opaque(mi.Float, self.zmin)
        zmax = dr.opaque(mi.Float, self.zmax)
        parts = []
        for l0 in range(0, nl, chunk):
            n = min(chunk, nl - l0) * per_light
            k = dr.arange(mi.UInt32, n)
            # PCG32 seeds lane k with (initstate + k, initseq + k); lanes count over all chunks
            base = dr.opaque(mi.UInt64, l0 * per_light)
            t = k // spp
            x = t % W
            y = (t // W) % H
            li = t // (W * H) + dr.opaque(mi.UInt32, l0)
            sampler = mi.PCG32(n, state + base, base)
            px = (mi.Float(x) + sampler.next_float32()) / W
            py = (mi.Float(y) + sampler.next_float32()) / H
            l = mi.Vector3f(dr.gather(mi.Float, lx, li), dr.gather(mi.Float, ly, li),
                            dr.gather(mi.Float, lz, li))
            L = _radiance(mi, self.scene, px, py, vv, l, sampler, self.depth, zmin, zmax)
            m = n // spp
            out = dr.zeros(mi.Float, 3 * m)
            j = dr.arange(mi.UInt32, m) * 3
            for c in range(3):
                dr.scatter(out, dr.block_sum(L[c], spp) * (1.0 / spp), j + c)
            dr.eval(out)
            parts.append(out)
        flat = parts[0] if len(parts) == 1 else dr.concat(parts)
        return C.TensorXf(C.Float(flat), shape=(nl, H, W, 3))

    def _view_scalar(self, v, lights, seed_key):
        import mitsuba as mi
        H = W = self.size
        spp = self.spp
        out = []
        vv = mi.Vector3f(*v)
        state = self._stream_state(seed_key)
        lane = 0
        for li, lvec in enumerate(lights):
            l = mi.Vector3f(*lvec)
            for y in range(H):
                for x in range(W):
                    acc = [0.0, 0.0, 0.0]
                    for _ in range(spp):
                        # the stream of vector lane k: (initstate + k, initseq + k)
                        sampler = mi.PCG32(1, (state + lane) & 0xFFFFFFFFFFFFFFFF, lane)
                        lane += 1
                        px = (x + sampler.next_float32()) / W
                        py = (y + sampler.next_float32()) / H
                        L = _radiance(mi, self.scene, px, py, vv, l, sampler, self.depth,
                                      self.zmin, self.zmax)
                        for c in range(3):
                            acc[c] += float(L[c])
                    out.extend(a / spp for a in acc)
        return C.tensor(out, (len(lights), H, W, 3))
