"""Shared fixtures: small analytic BTFs for format and tool tests, plugin test helpers, and
the bytes of ``.rbtf`` / ``.pwt`` containers taken apart and put together again."""

from __future__ import annotations

import math
import os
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
