"""Shared fixtures: small analytic BTFs for format and tool tests, plugin test helpers, and
the bytes of ``.rbtf`` / ``.pwt`` containers taken apart and put together again."""

from __future__ import annotations

import math
import os
import random
import struct
import subprocess
import sys
import zlib

import drjit as dr
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.container import (ENTRY, PREFIX_BYTES, VIEW_ENTRY_BYTES, fixed_bytes,
                                   table_offset)
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions

SMALL_RINGS = ((0.0, 1, 0.0), (30.0, 4, 0.0), (60.0, 4, 45.0))

#: the repository root
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def analytic_view(i, views: Directions, lights: Directions, width: int, height: int):
    """A deterministic, spatially and directionally varying view tensor.

    value(l, y, x, c) = (0.2 + 0.15 c + 0.3 * pattern(x, y) * (1 + 0.2 i)) * cos(theta_l) + 0.05
    """
    nl = len(lights)
    n = nl * height * width * 3
    idx = dr.arange(C.UInt32, n)
    c = idx % 3
    x = (idx // 3) % width
    y = (idx // (3 * width)) % height
    l_ = idx // (3 * width * height)
    cos_l = dr.gather(C.Float, C.Float([math.cos(math.radians(t)) for t in lights.theta]), l_)
    fx = C.Float(x) / width
    fy = C.Float(y) / height
    pattern = 0.5 + 0.5 * dr.sin(6.2831853 * fx) * dr.cos(6.2831853 * 2 * fy)
    v = (0.2 + 0.15 * C.Float(c) + 0.3 * pattern * (1.0 + 0.2 * i)) * cos_l + 0.05
    return C.TensorXf(v, shape=(nl, height, width, 3))


def max_abs_diff(a, b):
    """Largest absolute difference of two tensors' values."""
    return float(dr.max(dr.abs(a.array - b.array), axis=None)[0])


def make_btf(width=6, height=4, rings=SMALL_RINGS, name="analytic"):
    d = Directions.from_rings(rings)
    return FunctionBTF(lambda i: analytic_view(i, d, d, width, height), d, d, width, height,
                       name=name)


@pytest.fixture
def small_btf():
    return make_btf()


#: Mitsuba variants the plugin tests run in
PLUGIN_VARIANTS = ["scalar_rgb"] + (["llvm_ad_rgb"] if dr.has_backend(dr.JitBackend.LLVM) else [])


@pytest.fixture(params=PLUGIN_VARIANTS)
def variant(request):
    """Each plugin variant in turn, with the project's BSDFs registered for it."""
    import mitsuba as mi
    import pwt_mitsuba
    mi.set_variant(request.param)
    pwt_mitsuba.register()
    return request.param


def make_si(uv, wi, n=None):
    """A surface interaction at ``uv`` seen from ``wi`` with the identity shading frame
    (``n`` lanes when given; ``uv`` / ``wi`` may be tuples or arrays)."""
    import mitsuba as mi
    si = dr.zeros(mi.SurfaceInteraction3f) if n is None else dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = uv if isinstance(uv, mi.Point2f) else mi.Point2f(*uv)
    si.wi = wi if isinstance(wi, mi.Vector3f) else mi.Vector3f(*wi)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    return si


def eval_points(bsdf, points):
    """``bsdf.eval`` at ``points`` = [(uv, wi, wo), ...] -> [[r, g, b], ...] (Python floats).

    On JIT variants every point is one lane of a single evaluation: one kernel, not one per
    point (a point's Python-float directions would be compiled into its kernel as literals).
    """
    import mitsuba as mi
    ctx = mi.BSDFContext()
    if not dr.is_jit_v(mi.Float):
        return [[channel(bsdf.eval(ctx, make_si(uv, wi), mi.Vector3f(*wo)), c) for c in range(3)]
                for uv, wi, wo in points]
    n = len(points)
    col = lambda k, j: [p[k][j] for p in points]  # noqa: E731
    si = make_si(mi.Point2f(col(0, 0), col(0, 1)), mi.Vector3f(col(1, 0), col(1, 1), col(1, 2)), n)
    val = bsdf.eval(ctx, si, mi.Vector3f(col(2, 0), col(2, 1), col(2, 2)))
    return [[float(val[c][k]) for c in range(3)] for k in range(n)]


def channel(v, k) -> float:
    """Channel ``k`` of a colour from a one-lane evaluation, as a Python float."""
    x = v[k]
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def split_container(data: bytes, n_views):
    """The parts of the container bytes ``data`` (``.rbtf`` / ``.pwt``, layout in
    :mod:`pwt_mitsuba.container`), for tests that rewrite a valid file; nothing is checked.

    ``n_views``: the number of views, or a function of the header bytes returning it (the
    format's header decides).  Returns ``(magic, version, header_bytes, blocks)``;
    :func:`join_container` puts them together again.
    """
    # the u32 version and u32 header length are the last fields before the header
    version, hlen = struct.unpack_from("<II", data, PREFIX_BYTES - 8)
    header = data[PREFIX_BYTES:PREFIX_BYTES + hlen]
    nv = n_views(header) if callable(n_views) else n_views
    t0 = table_offset(hlen)
    blocks = []
    for i in range(nv):
        off, n, _ = ENTRY.unpack_from(data, t0 + i * VIEW_ENTRY_BYTES)
        blocks.append(data[off:off + n])
    return data[:PREFIX_BYTES - 8], version, header, blocks


def join_container(magic: bytes, version: int, header: bytes, blocks) -> bytes:
    """The container bytes :func:`pwt_mitsuba.container.write_container` writes for these
    parts (CRCs and view table computed), in memory."""
    off = fixed_bytes(len(header)) + len(blocks) * VIEW_ENTRY_BYTES
    table = b""
    for b in blocks:
        table += ENTRY.pack(off, len(b), zlib.crc32(b))
        off += len(b)
    return b"".join([magic, struct.pack("<II", version, len(header)), header,
                     struct.pack("<I", zlib.crc32(header)), table,
                     struct.pack("<I", zlib.crc32(table)), *blocks])


def subprocess_env():
    """The environment for a child Python: this one with the repository root first on
    ``PYTHONPATH``."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))


#: a child Python running ``main(sys.argv[2:])`` of the module ``sys.argv[1]`` with every
#: raw-BTF view read announced on stderr (``VIEW i``) and slowed by 0.3 s
SLOW_READS = r"""
import sys, time
from pwt_mitsuba.formats import rawbtf
orig = rawbtf.RawBTF._read_view
def slow(self, i):
    print(f"VIEW {i}", file=sys.stderr, flush=True)
    time.sleep(0.3)
    return orig(self, i)
rawbtf.RawBTF._read_view = slow
import importlib
m = importlib.import_module(sys.argv[1])
sys.exit(m.main(sys.argv[2:]))
"""


def interrupt_slow_writer(module, args, sig, at_view, cwd, on_view=None):
    """Run the command ``module`` (``main(args)``, reading a ``.rbtf`` input) in a real
    process whose view reads are slowed (:data:`SLOW_READS`), and send it the signal
    ``sig`` when it starts reading view ``at_view`` -- after ``on_view()`` when given (a
    check of the half-written output, say).  The child is killed if anything goes wrong.

    Returns ``(returncode, stderr)``: the child's exit status and all it wrote to stderr.
    """
    proc = subprocess.Popen([sys.executable, "-c", SLOW_READS, module, *map(str, args)],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=subprocess_env(), cwd=str(cwd))
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if line.strip() == f"VIEW {at_view}":
                if on_view is not None:
                    on_view()
                proc.send_signal(sig)
                break
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(seen) + (rest or "")


# -- BTFs and encoders of the PWT encoder's tests ----------------------------------------

#: the light rings of the encoder tests' BTFs (41 lights)
RINGS = ((0.0, 1, 0.0), (20.0, 6, 0.0), (40.0, 10, 0.0), (60.0, 12, 15.0), (75.0, 12, 0.0))


def glossy_btf(size=32, rings=RINGS, n_views=7, gloss=30.0):
    """texture x tilted-normal diffuse + glossy lobe, view-dependent shift (analytic)."""
    lights = Directions.from_rings(rings)
    views = Directions.from_rings(rings[:2])
    views = Directions(views.theta[:n_views], views.phi[:n_views])
    L = lights.xyz()
    lx, ly, lz = (C.Float([v[k] for v in L]) for k in range(3))
    nl = len(lights)

    def view(i):
        vx, vy, vz = views.xyz()[i]
        p = dr.arange(C.UInt32, nl * size * size * 3)
        c = p % 3
        x = (p // 3) % size
        y = (p // (3 * size)) % size
        l_ = p // (3 * size * size)
        fx = (C.Float(x) + 2.0 * vx) / size
        fy = (C.Float(y) + 2.0 * vy) / size
        tex = 0.5 + 0.25 * dr.sin(6.2831853 * 2 * fx) * dr.cos(6.2831853 * fy) \
            + 0.1 * dr.sin(6.2831853 * (3 * fx + 2 * fy))
        alb = tex * dr.select(c == 0, 0.8, dr.select(c == 1, 0.5, 0.3))
        gx, gy, gz = (dr.gather(C.Float, a, l_) for a in (lx, ly, lz))
        nx, ny = 0.3 * dr.cos(6.2831853 * 2 * fx), 0.2 * dr.sin(6.2831853 * fy)
        nz = dr.sqrt(1 - nx * nx - ny * ny)
        cosl = dr.maximum(gx * nx + gy * ny + gz * nz, 0.0)
        hx, hy, hz = gx + vx, gy + vy, gz + vz
        ch = dr.maximum((hx * nx + hy * ny + hz * nz) / dr.sqrt(hx * hx + hy * hy + hz * hz), 0.0)
        v = alb * cosl + 0.3 * dr.power(ch, gloss) * cosl
        return C.TensorXf(v, shape=(nl, size, size, 3))

    return FunctionBTF(view, views, lights, size, size, name="glossy")


def poly_btf(size=8, degree=3, rings=RINGS):
    """Exactly a degree-`degree` polynomial in paraboloid (u, v), texel-varying coefficients."""
    lights = Directions.from_rings(rings)
    views = Directions((0.0, 30.0), (0.0, 90.0))
    uv = lights.paraboloid()
    mon = [(d - j, j) for d in range(degree + 1) for j in range(d + 1)]
    M = C.Float([u ** a * v ** b for u, v in uv for a, b in mon])
    nm, nl = len(mon), len(lights)

    def view(i):
        p = dr.arange(C.UInt32, nl * size * size * 3)
        t = (p // 3) % (size * size)
        c = p % 3
        l_ = p // (3 * size * size)
        out = dr.zeros(C.Float, dr.width(p))
        for k in range(nm):
            coef = dr.sin(C.Float(t) * (0.37 + 0.11 * k) + C.Float(c) * 1.3 + k + i) / (1 + k)
            out += coef * dr.gather(C.Float, M, l_ * nm + k)
        return C.TensorXf(out + 1.0, shape=(nl, size, size, 3))

    return FunctionBTF(view, views, lights, size, size, name="poly")


def analysed(**kw):
    """An analysed :class:`encoder.pwt.PWTEncoder` of a small glossy BTF (``close`` it)."""
    from encoder.pwt import PWTEncoder
    enc = PWTEncoder(glossy_btf(size=16, n_views=7), depth=1, max_degree=3, progress=False,
                     **kw)
    enc.analyse()
    return enc


def random_disk(n, seed):
    """``n`` random points in the disk of radius 0.8 (paraboloid coordinates), seeded."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        r, a = 0.8 * math.sqrt(rng.random()), rng.random() * 2 * math.pi
        out.append((r * math.cos(a), r * math.sin(a)))
    return out


# -- checks both BSDFs' tests share ------------------------------------------------------
def sample_weight_is_eval_over_pdf(spec):
    """``sample``'s weight is ``eval / pdf`` at the sampled direction, lane by lane (also
    with stochastic filtering: the choices hash the same inputs in both calls)."""
    import mitsuba as mi
    bsdf = mi.load_dict(spec)
    n = 4096
    s = mi.PCG32(n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(s.next_float32() * 4, s.next_float32() * 4)
    si.wi = mi.warp.square_to_cosine_hemisphere(mi.Point2f(s.next_float32(), s.next_float32()))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.p = mi.Point3f(s.next_float32(), s.next_float32(), 0.0)
    ctx = mi.BSDFContext()
    bs, weight = bsdf.sample(ctx, si, s.next_float32(),
                             mi.Point2f(s.next_float32(), s.next_float32()))
    val, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    ok = pdf > 1e-3
    assert dr.count(ok)[0] > n // 2
    assert dr.all(dr.abs(pdf - bs.pdf) <= 1e-5 * pdf)
    for c in range(3):
        want = val[c] / dr.maximum(pdf, 1e-12)
        assert dr.all(dr.select(ok, dr.abs(weight[c] - want) <= 1e-4 * dr.abs(want) + 1e-6,
                                True))


def _context_outputs(bsdf, ctx, n=48):
    """``eval``, ``pdf``, ``eval_pdf`` and ``sample`` at ``n`` fixed lookups as host arrays
    ``[n, k]`` (JIT variants: one call of ``n`` lanes; scalar: one call per lookup)."""
    import mitsuba as mi
    import numpy as np
    rng = random.Random(11)

    def upper():                                    # a direction above the surface
        z, phi = rng.uniform(0.05, 1.0), rng.uniform(0.0, 2.0 * math.pi)
        r = math.sqrt(1.0 - z * z)
        return (r * math.cos(phi), r * math.sin(phi), z)

    pts = [((rng.uniform(-1, 2), rng.uniform(-1, 2)), upper(), upper(), rng.random(),
            (rng.random(), rng.random())) for _ in range(n if dr.is_jit_v(mi.Float) else 12)]

    def call(uv, wi, wo, s1, s2, lanes=None):
        si = make_si(uv, wi, lanes)
        bs, weight = bsdf.sample(ctx, si, s1, s2)
        ev, pd = bsdf.eval_pdf(ctx, si, wo)
        parts = {"eval": bsdf.eval(ctx, si, wo), "pdf": bsdf.pdf(ctx, si, wo),
                 "ep_eval": ev, "ep_pdf": pd, "wo": bs.wo, "s_pdf": bs.pdf,
                 "type": bs.sampled_type, "weight": weight}
        out = {}
        for k, v in parts.items():                  # [lanes, channels]; zeros may be 1 lane
            c = 1 if k in ("pdf", "ep_pdf", "s_pdf", "type") else 3
            out[k] = np.broadcast_to(np.array(v, dtype=np.float64).reshape(c, -1),
                                     (c, lanes or 1)).T
        return out

    if not dr.is_jit_v(mi.Float):
        rows = [call(uv, wi, mi.Vector3f(*wo), s1, mi.Point2f(*s2)) for uv, wi, wo, s1, s2 in pts]
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    col = lambda k, j: [p[k][j] for p in pts]  # noqa: E731
    return call(mi.Point2f(col(0, 0), col(0, 1)),
                mi.Vector3f(col(1, 0), col(1, 1), col(1, 2)),
                mi.Vector3f(col(2, 0), col(2, 1), col(2, 2)),
                mi.Float([p[3] for p in pts]), mi.Point2f(col(4, 0), col(4, 1)), len(pts))


def check_context(spec):
    """A context that excludes DiffuseReflection (by type or by component) gets zeros from
    ``eval``, ``pdf``, ``eval_pdf`` and an invalid ``sample`` (pdf 0, no sampled type,
    weight 0), as from Mitsuba's ``diffuse``; the default context the values of a
    DiffuseReflection-only one, non-zero, ``eval`` the BTF value itself."""
    import mitsuba as mi
    import numpy as np
    from pwt_mitsuba.plugins.spectrum import from_rgb
    bsdf = mi.load_dict(spec)
    glossy = mi.BSDFContext(mi.TransportMode.Radiance, +mi.BSDFFlags.GlossyReflection)
    other = mi.BSDFContext()
    other.component = 1
    for ctx in (glossy, other):
        assert not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection)
        for name, v in _context_outputs(bsdf, ctx).items():
            if name != "wo":
                assert np.all(v == 0), (spec, ctx, name)
    default = _context_outputs(bsdf, mi.BSDFContext())
    diffuse = _context_outputs(bsdf, mi.BSDFContext(mi.TransportMode.Radiance,
                                                    +mi.BSDFFlags.DiffuseReflection))
    for name in default:
        assert np.array_equal(default[name], diffuse[name]), (spec, name)
    for name in ("eval", "pdf", "ep_eval", "ep_pdf", "s_pdf", "weight"):
        assert np.count_nonzero(default[name]) > default[name].size // 2, (spec, name)
    assert np.all(default["type"] == int(mi.BSDFFlags.DiffuseReflection))
    assert np.array_equal(default["eval"], default["ep_eval"])
    assert np.array_equal(default["pdf"], default["ep_pdf"])
    si = make_si((0.3, 0.7), (0.2, -0.1, 0.97))
    wo = mi.Vector3f(-0.3, 0.4, 0.866)
    want = np.array(from_rgb(bsdf._value(si, wo, True)[0], si), dtype=np.float64)
    got = np.array(bsdf.eval(mi.BSDFContext(), si, wo), dtype=np.float64)
    assert np.array_equal(got, want) and np.all(got > 0), (spec, got, want)


def cli(module, args, capsys):
    """Run the command-line tool ``encoder.cli.<module>`` in this process; returns
    (exit status, stderr)."""
    import importlib
    m = importlib.import_module(f"encoder.cli.{module}")
    try:
        rc = m.main(args)
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err
