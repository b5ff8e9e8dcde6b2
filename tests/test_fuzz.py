"""Mutation fuzzing of every BTF reader: only :class:`BTFError` may come out.

Each reader gets a small valid *seed* file, written by the project's own
writers (or, for FMF, byte by byte as in ``test_ubo2014``), and hypothesis
draws short lists of mutations of it:

* raw byte mutations of the file -- truncation, bit flips, byte and
  little-endian 16/32/64-bit field overwrites with boundary values (0, 1,
  2**31, 2**32 - 1, the file length ...), inserted and deleted bytes;
  ``hot`` variants aim them at the header region where the size fields live;
* structure-aware mutations that get past the checksums: for ``.rbtf`` and
  ``.pwt`` the JSON header fields (set to boundary numbers, NaN, wrong types,
  deleted, lists shortened) and the bytes of a view block, with every CRC-32
  recomputed; for UBO2003 zips and image folders the member images (bytes
  mutated, renamed, dropped, duplicated, foreign members added), the archive
  rebuilt.

Each input is opened with :func:`pwt_mitsuba.formats.open_btf` and every view
decoded (``.pwt`` also at an unmeasured light) under :func:`run_guarded`, which
turns into a failure anything but success or :class:`BTFError`: another
exception type, more than ``TIME_LIMIT_S`` seconds (SIGALRM), a Python/numpy
allocation peak above ``PY_PEAK_LIMIT`` (tracemalloc) or a resident-memory
high-water mark more than ``RSS_LIMIT`` above its start (``/proc/self``
``VmHWM``, reset per input through ``clear_refs``; this sees Dr.Jit's and
Mitsuba's native allocations that tracemalloc does not).

The default suite runs ``PWT_FUZZ_EXAMPLES`` (default 100) examples per
reader, derandomised so CI is reproducible; ``bench/fuzz_long.py`` reuses the
seeds, mutations and guard for >= 10,000 random inputs per reader.

Example
-------
>>> seed = Seed("demo", b"0123456789", hot=((0, 4),))
>>> mutate_bytes(seed.data, [("trunc", 4, 0, 0)], seed.hot)
b'0123'
>>> mutate_bytes(b"\\x00\\x00", [("flip", 1, 0, 3)], ())
b'\\x00\\x08'
"""

from __future__ import annotations

import contextlib
import faulthandler
import io
import json
import os
import shutil
import signal
import struct
import sys
import tempfile
import time
import tracemalloc
import traceback
import zipfile
import zlib
from dataclasses import dataclass, field

import pytest

from conftest import join_container, split_container
from pwt_mitsuba import compute as C
from pwt_mitsuba import kinds, pwtfile
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.container import VIEW_ENTRY_BYTES, table_offset
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats import rawbtf

__all__ = ["Seed", "READERS", "build_seeds", "mutate_bytes", "apply_ops", "run_guarded",
           "Failure", "OPS", "random_ops", "TIME_LIMIT_S", "PY_PEAK_LIMIT", "RSS_LIMIT"]

#: seconds one input may take (open + decode every view)
TIME_LIMIT_S = 20.0
#: tracemalloc peak (Python objects, numpy buffers) allowed per input
PY_PEAK_LIMIT = 48 << 20
#: growth of the resident high-water mark allowed per input (native allocations)
RSS_LIMIT = 384 << 20

#: boundary values for overwritten size fields
INTERESTING = (0, 1, 2, 3, 4, 7, 8, 15, 16, 127, 128, 255, 256, 0x7FFF, 0x8000, 0xFFFF,
               0x10000, 0x100000, 0x1000000, 0x10000000, 0x3FFFFFFF, 0x40000000, 0x7FFFFFFF,
               0x80000000, 0xFFFFFFF0, 0xFFFFFFFE, 0xFFFFFFFF)
#: replacement values for JSON header fields
JSON_VALUES = (0, -1, 1, 2, 3, 7, 64, 65, 1 << 16, (1 << 31) - 1, 1 << 31, 1 << 32, 1 << 62,
               1 << 64, 1e308, -1e308, 0.5, -0.0, float("nan"), float("inf"), -float("inf"),
               None, True, "", "x", "pwt", "float64", [], [0], [1.0, 2.0], {}, {"a": 1},
               [[0.0]], 91.0, -5.0)

#: mutation operators: (name, x, y, z) with three non-negative integers each
OPS = ("trunc", "flip", "byte", "u16", "u32", "u64", "hot-u32", "hot-flip", "hot-byte",
       "insert", "delete", "json-set", "json-del", "json-list", "json-text",
       "blk-flip", "blk-trunc", "blk-byte", "blk-u32", "blk-extend",
       "mem-flip", "mem-trunc", "mem-byte", "mem-u32", "mem-rename", "mem-drop",
       "mem-dupe", "mem-junk", "mem-swap")


@dataclass
class Seed:
    """A valid input and what the mutators need to know about it.

    ``data``: the file bytes (``None`` for folders); ``hot``: byte ranges
    holding header fields; ``container``: ``"crc"`` (``.rbtf`` / ``.pwt``
    layout: header, view table and blocks under CRC-32), ``"zip"``,
    ``"folder"`` or ``"raw"``; ``members``: [(name, bytes)] of image sets.
    """

    name: str
    data: bytes | None = None
    hot: tuple = ()
    container: str = "raw"
    magic: bytes = b""
    zlib_header: bool = False
    members: list = field(default_factory=list)


# ---------------------------------------------------------------------------
# seeds
# ---------------------------------------------------------------------------
def _seed_btf(width=8, height=8, n_views=2, n_lights=7, value=None):
    """A small analytic BTF: ``n_views`` views and ``n_lights`` lights (>= 6 for PTM)."""
    import drjit as dr
    views = Directions.from_rings(((0.0, 1, 0.0), (45.0, n_views - 1, 30.0))) \
        if n_views > 1 else Directions((0.0,), (0.0,))
    lights = Directions.from_rings(((0.0, 1, 0.0), (40.0, n_lights - 1, 0.0))) \
        if n_lights > 1 else Directions((0.0,), (0.0,))

    def fn(i):
        n = n_lights * height * width * 3
        p = dr.arange(C.UInt32, n)
        x = C.Float((p // 3) % width) / width
        l_ = C.Float(p // (3 * width * height))
        v = 0.3 + 0.2 * dr.sin(6.28 * x + 0.3 * l_) + 0.05 * C.Float(p % 3) + 0.1 * i
        return C.TensorXf(v, shape=(n_lights, height, width, 3))
    return FunctionBTF(fn, views, lights, width, height, name="seed")


def _crc_seed(name, path, magic, zlib_header):
    data = open(path, "rb").read()
    hlen = len(split_container(data, 0)[2])
    # hot: version, header length, header, its CRC and the first 4 view table entries
    return Seed(name, data, hot=((8, table_offset(hlen) + 4 * VIEW_ENTRY_BYTES),),
                container="crc", magic=magic, zlib_header=zlib_header)


def _members_of_zip(path):
    with zipfile.ZipFile(path) as z:
        return [(i.filename, z.read(i)) for i in z.infolist()]


def build_seeds(folder) -> dict:
    """Write one small valid input per reader into ``folder``; returns {reader: Seed}."""
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    os.makedirs(folder, exist_ok=True)
    b = _seed_btf()
    seeds = {}
    from encoder import render_plan

    def encode_rotated(name, coder):
        """``b`` encoded with its principal subspace in the header (the render field's
        rotation, version 2), which a file this small keeps only when the share is raised."""
        p = os.path.join(folder, name)
        share = render_plan.ROTATION_SHARE
        render_plan.ROTATION_SHARE = 100.0
        try:
            encode_pwt(b, p, target=Target("psnr", 30.0), depth=1, max_degree=2, coder=coder,
                       progress=False)
        finally:
            render_plan.ROTATION_SHARE = share
        return p, pwtfile.open_pwt(p)

    p, f = encode_rotated("seed-pwt.pwt", "lzma")
    if f.render_rotation is None:
        raise AssertionError("the pwt fuzz seed has no rotation field")
    seeds["pwt"] = _crc_seed("pwt", p, pwtfile.MAGIC, True)
    # range coded (issue 29): its bands, light functions and subspace by the range coder
    p, f = encode_rotated("seed-pwt-range.pwt", "range")
    if f.render_rotation is None or f.kind.codec != "range-laplace-v2":
        raise AssertionError("the pwt-range fuzz seed is not range coded with a rotation")
    seeds["pwt-range"] = _crc_seed("pwt-range", p, pwtfile.MAGIC, True)
    for kind in ("ptm-rgb", "ptm-lrgb"):
        p = os.path.join(folder, f"seed-{kind}.pwt")
        encode_ptm(_seed_btf(4, 4), p, kind=kind, progress=False)
        seeds[kind] = _crc_seed(kind, p, pwtfile.MAGIC, True)
    p = os.path.join(folder, "seed-pca.pwt")
    encode_pca(_seed_btf(4, 4), p, components=2, progress=False)
    seeds["pca"] = _crc_seed("pca", p, pwtfile.MAGIC, True)
    for dtype in ("float16", "float32"):
        p = os.path.join(folder, f"seed-{dtype}.rbtf")
        write_btf(_seed_btf(4, 3, 2, 3), p, dtype=dtype)
        seeds[f"rbtf-{dtype}"] = _crc_seed(f"rbtf-{dtype}", p, rawbtf.MAGIC, False)
    small = _seed_btf(4, 3, 2, 3)
    p = os.path.join(folder, "seed-dfmf.btf")
    write_dfmf(small, p, components=2, color_model=1, dtype="float16", progress=False,
               power_iterations=1)
    data = open(p, "rb").read()
    # header (signature .. DFMF colour matrix) and the three factor size records
    rows, cols, k = 6, 12, 2
    chan = 13 + (k + rows * k + cols * k) * 2
    start = len(data) - 3 * chan
    hot = ((0, start + 13),) + tuple((start + c * chan, start + c * chan + 13) for c in (1, 2))
    seeds["dfmf"] = Seed("dfmf", data, hot=hot)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from test_ubo2014 import fmf_bytes
    data = fmf_bytes(drr=1, header_version=2, ss=2)
    seeds["fmf"] = Seed("fmf", data, hot=((0, len(data) - 2 * (2 + 18 * 2 + 6 * 2)),))
    # UBO2003: 2 views x 2 lights of 4 x 3 images, one of each image kind
    z = os.path.join(folder, "seed.zip")
    write_btf(_seed_btf(4, 3, 2, 2), z, image_format="png")
    members = _members_of_zip(z)
    enc = {}
    for kind in ("jpg", "exr", "hdr"):
        q = os.path.join(folder, f"seed-{kind}.zip")
        write_btf(_seed_btf(4, 3, 2, 2), q, image_format=kind)
        enc[kind] = _members_of_zip(q)
    mixed = [members[0]] + [enc[k][i] for i, k in ((1, "jpg"), (2, "exr"), (3, "hdr"))]
    seeds["zip"] = Seed("zip", container="zip", members=mixed)
    seeds["zip"].data = _zip_bytes(mixed)
    seeds["folder"] = Seed("folder", container="folder", members=mixed)
    return seeds


#: reader name -> what it reads (the long run reports per reader)
READERS = ("pwt", "pwt-range", "ptm-rgb", "ptm-lrgb", "pca", "rbtf-float16", "rbtf-float32", "dfmf", "fmf",
           "zip", "folder")


# ---------------------------------------------------------------------------
# mutations
# ---------------------------------------------------------------------------
def _pos(n, x):
    return x % n if n else 0


def _hot_pos(hot, n, x):
    spans = [(a, min(b, n)) for a, b in hot if min(b, n) > a]
    if not spans:
        return _pos(n, x)
    total = sum(b - a for a, b in spans)
    x %= total
    for a, b in spans:
        if x < b - a:
            return a + x
        x -= b - a
    return spans[-1][0]


def _put(data, off, fmt, value):
    size = struct.calcsize(fmt)
    if len(data) < size:
        return data
    off = min(off, len(data) - size)
    return data[:off] + struct.pack(fmt, value) + data[off + size:]


def _interesting(y, z, n, cur=None):
    vals = INTERESTING + (n, n + 1, n - 1 if n else 0)
    if cur is not None:
        vals += (cur + 1, max(cur - 1, 0), cur * 2, cur + 4096)
    return vals[(y + z) % len(vals)]


def mutate_bytes(data: bytes, ops, hot) -> bytes:
    """Apply the raw byte operators of ``ops`` to ``data`` (others are ignored)."""
    for op, x, y, z in ops:
        n = len(data)
        if op == "trunc":
            data = data[:_pos(n, x)]
        elif op in ("flip", "hot-flip") and n:
            p = _pos(n, x) if op == "flip" else _hot_pos(hot, n, x)
            data = data[:p] + bytes([data[p] ^ (1 << (z % 8))]) + data[p + 1:]
        elif op in ("byte", "hot-byte") and n:
            p = _pos(n, x) if op == "byte" else _hot_pos(hot, n, x)
            data = data[:p] + bytes([(y + z) % 256]) + data[p + 1:]
        elif op in ("u16", "u32", "u64", "hot-u32") and n:
            fmt = {"u16": "<H", "u64": "<Q"}.get(op, "<I")
            p = _pos(n, x) if op != "hot-u32" else _hot_pos(hot, n, x)
            size = struct.calcsize(fmt)
            cur = struct.unpack_from(fmt, data, min(p, max(n - size, 0))) if n >= size else (0,)
            v = _interesting(y, z, n, cur[0]) % (1 << (8 * size))
            data = _put(data, p, fmt, v)
        elif op == "insert":
            p = _pos(n + 1, x)
            data = data[:p] + bytes([z % 256]) * (1 + y % 64) + data[p:]
        elif op == "delete" and n:
            p = _pos(n, x)
            data = data[:p] + data[p + 1 + y % 64:]
    return data


def _leaves(obj, prefix=()):
    """Every key path of a JSON document (dict keys and list indices), parents first."""
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k in sorted(obj):
            out += _leaves(obj[k], prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:8]):
            out += _leaves(v, prefix + (i,))
    return out


def _json_op(h, op, x, y, z):
    """Mutate the header dict ``h`` in place."""
    paths = _leaves(h)
    if not paths:
        return
    path = paths[x % len(paths)]
    parent = h
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    if op == "json-set":
        parent[key] = JSON_VALUES[(y + z) % len(JSON_VALUES)]
    elif op == "json-del":
        del parent[key]
    elif op == "json-list":
        v = parent[key]
        if isinstance(v, list):
            parent[key] = v[:y % (len(v) + 1)] if z % 2 else v + v[:1 + y % 3]


def _parse_crc(seed, data):
    """Header dict, header text and view blocks of a ``.rbtf`` / ``.pwt`` seed."""
    def text_of(hb):
        return zlib.decompress(hb) if seed.zlib_header else hb

    _, version, hb, blocks = split_container(
        data, lambda hb: len(json.loads(text_of(hb).decode("utf-8"))["view_dirs"]["theta"]))
    text = text_of(hb)
    return version, json.loads(text.decode("utf-8")), text, blocks


def _build_crc(seed, version, text, blocks):
    hb = zlib.compress(text, 9) if seed.zlib_header else text
    return join_container(seed.magic, version, hb, list(blocks))


_RAW = {"blk-flip": "flip", "blk-trunc": "trunc", "blk-byte": "byte", "blk-u32": "u32",
        "mem-flip": "flip", "mem-trunc": "trunc", "mem-byte": "byte", "mem-u32": "u32"}


def _mutate_crc(seed, ops):
    version, h, text, blocks = _parse_crc(seed, seed.data)
    changed = False
    raw_text = None
    for op, x, y, z in ops:
        if op in ("json-set", "json-del", "json-list"):
            _json_op(h, op, x, y, z)
            changed = True
        elif op == "json-text":
            base = raw_text if raw_text is not None else json.dumps(h, sort_keys=True).encode()
            raw_text = mutate_bytes(base, [(("flip", "byte", "trunc", "insert", "delete")[z % 5],
                                            x, y, z)], ())
        elif op.startswith("blk-") and blocks:
            i = y % len(blocks)
            if op == "blk-extend":
                blocks[i] = blocks[i] + bytes([z % 256]) * (1 + x % 300)
            else:
                blocks[i] = mutate_bytes(blocks[i], [(_RAW[op], x, z, z)], ())
            changed = True
    if raw_text is not None:
        text = raw_text
    elif changed:
        text = json.dumps(h, sort_keys=True).encode("utf-8")
    if changed or raw_text is not None:
        data = _build_crc(seed, version, text, blocks)
    else:
        data = seed.data
    return mutate_bytes(data, ops, seed.hot)


_NAME_CHARS = b"0123456789tlpv _./x"


def _mutate_members(seed, ops):
    members = [list(m) for m in seed.members]
    for op, x, y, z in ops:
        if not op.startswith("mem-"):
            continue
        if op == "mem-junk":
            members.append([f"junk{x % 7}.txt", bytes([y % 256]) * (z % 40)])
            continue
        if not members:
            continue
        i = y % len(members)
        if op in _RAW:
            members[i][1] = mutate_bytes(members[i][1], [(_RAW[op], x, z, z)], ((0, 64),))
        elif op == "mem-rename":
            nm = members[i][0].encode()
            p = x % len(nm)
            nm = nm[:p] + bytes([_NAME_CHARS[z % len(_NAME_CHARS)]]) + nm[p + 1:]
            members[i][0] = nm.decode("ascii")
        elif op == "mem-drop":
            del members[i]
        elif op == "mem-dupe":
            members.append([f"dup{x % 3}/" + members[i][0].split("/")[-1], members[i][1]])
        elif op == "mem-swap":
            j = x % len(members)
            members[i][1], members[j][1] = members[j][1], members[i][1]
    return [tuple(m) for m in members]


def _zip_bytes(members) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        seen = set()
        for name, data in members:
            if name in seen or not name.strip("/. ") or name.endswith("/"):
                continue
            seen.add(name)
            zf.writestr(zipfile.ZipInfo(name, date_time=(2003, 1, 1, 0, 0, 0)), data)
    return buf.getvalue()


def _safe_member_path(root, name):
    parts = [p for p in name.split("/") if p not in ("", ".", "..")]
    if not parts:
        return None
    return os.path.join(root, *parts)


def apply_ops(seed: Seed, ops, folder) -> str:
    """Write the mutated input to a new file or folder in ``folder``; returns its path."""
    if seed.container == "folder":
        root = tempfile.mkdtemp(prefix="in-", dir=folder)
        for name, data in _mutate_members(seed, ops):
            p = _safe_member_path(root, name)
            if p is None or os.path.isdir(p):
                continue
            with contextlib.suppress(OSError):   # a member named like an existing folder
                os.makedirs(os.path.dirname(p), exist_ok=True)
                with open(p, "wb") as f:
                    f.write(data)
        return root
    if seed.container == "zip":
        data = seed.data if not any(o[0].startswith("mem-") for o in ops) \
            else _zip_bytes(_mutate_members(seed, ops))
        data = mutate_bytes(data, ops, ((0, 64),))
    elif seed.container == "crc":
        data = _mutate_crc(seed, ops)
    else:
        data = mutate_bytes(seed.data, ops, seed.hot)
    fd, p = tempfile.mkstemp(prefix="in-", dir=folder)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return p


def ops_for(seed: Seed) -> tuple:
    """The operators that make sense for ``seed``."""
    raw = ("trunc", "flip", "byte", "u16", "u32", "u64", "hot-u32", "hot-flip", "hot-byte",
           "insert", "delete")
    if seed.container == "crc":
        return raw + ("json-set", "json-del", "json-list", "json-text", "json-set", "json-set",
                      "blk-flip", "blk-trunc", "blk-byte", "blk-u32", "blk-extend")
    if seed.container in ("zip", "folder"):
        mem = ("mem-flip", "mem-trunc", "mem-byte", "mem-u32", "mem-rename", "mem-drop",
               "mem-dupe", "mem-junk", "mem-swap", "mem-flip", "mem-u32")
        return mem if seed.container == "folder" else mem + raw
    return raw + ("hot-u32", "hot-u32", "hot-flip")


def random_ops(rng, seed: Seed, max_ops: int = 3) -> list:
    """Random operator list (the long run's generator; hypothesis draws the same shapes)."""
    names = ops_for(seed)
    return [(rng.choice(names), rng.getrandbits(32), rng.getrandbits(16), rng.getrandbits(8))
            for _ in range(rng.randint(1, max_ops))]


# ---------------------------------------------------------------------------
# the guarded target
# ---------------------------------------------------------------------------
class Failure(AssertionError):
    """An input made a reader misbehave (the message says how)."""


class _Timeout(BaseException):
    pass


def _exercise(path):
    with open_btf(path) as b:
        b.summary()
        for i in range(b.n_views):
            t = b.view(i)
            assert tuple(t.shape) == b.view_shape
        if isinstance(b, pwtfile.PWTBTF):
            t = b.eval_view(b.n_views - 1, Directions((33.0,), (101.0,)))
            assert tuple(t.shape) == (1, b.height, b.width, 3)


def _vm(key):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) << 10
    except OSError:
        pass
    return None


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _on_alarm(signum, frame):
    raise _Timeout()


def run_guarded(path, time_limit=TIME_LIMIT_S, py_limit=PY_PEAK_LIMIT, rss_limit=RSS_LIMIT):
    """Open and decode ``path``; returns ``"ok"`` or ``"BTFError"``, else raises :class:`Failure`.

    A hard backstop (``faulthandler``, 3 x ``time_limit``) ends the process with
    a traceback should a decoder hang inside C code where SIGALRM cannot reach.
    """
    if not tracemalloc.is_tracing():
        tracemalloc.start()
    tracemalloc.reset_peak()
    py0 = tracemalloc.get_traced_memory()[0]
    hwm_ok = _reset_hwm()
    rss0 = _vm("VmRSS")
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit)
    faulthandler.dump_traceback_later(3 * time_limit, exit=True)
    t0 = time.perf_counter()
    outcome, problem = "ok", None
    try:
        _exercise(path)
    except BTFError:
        outcome = "BTFError"
    except _Timeout:
        problem = f"no result within {time_limit:g} s"
    except BaseException as e:  # noqa: BLE001 -- anything else is the finding
        problem = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, old)
    dt = time.perf_counter() - t0
    py_peak = tracemalloc.get_traced_memory()[1] - py0
    rss_peak = (_vm("VmHWM") - rss0) if hwm_ok and rss0 is not None else 0
    if problem is None and py_peak > py_limit:
        problem = f"Python/numpy allocation peak {py_peak / 2**20:.1f} MiB"
    if problem is None and rss_peak > rss_limit:
        problem = f"resident memory grew by {rss_peak / 2**20:.1f} MiB"
    if problem is not None:
        raise Failure(f"{path}: {problem} (after {dt:.2f} s, outcome {outcome})")
    return outcome


# ---------------------------------------------------------------------------
# the quick run (default suite)
# ---------------------------------------------------------------------------
try:
    from hypothesis import HealthCheck, given, settings, strategies as st
except ImportError:  # pragma: no cover -- hypothesis is a test dependency
    given = None

EXAMPLES = int(os.environ.get("PWT_FUZZ_EXAMPLES", "100"))


@pytest.fixture(scope="module", autouse=True)
def _stop_tracing_after_module():
    """run_guarded starts tracemalloc; stop it so later test modules run at full speed."""
    was = tracemalloc.is_tracing()
    yield
    if not was:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    return build_seeds(str(tmp_path_factory.mktemp("fuzz-seeds")))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return str(tmp_path_factory.mktemp("fuzz-inputs"))


@pytest.mark.parametrize("reader", READERS)
def test_seed_is_valid_and_reads(seeds, scratch, reader):
    """Every seed is a valid file of its reader (so the mutations start from real data)."""
    p = apply_ops(seeds[reader], [], scratch)
    assert run_guarded(p) == "ok"
    b = open_btf(p)
    assert b.n_views == 2 and b.width in (3, 4, 8) and b.n_lights in (2, 3, 7)
    b.close()


if given is not None:
    def _ops_strategy(seed):
        return st.lists(st.tuples(st.sampled_from(ops_for(seed)), st.integers(0, 2 ** 32 - 1),
                                  st.integers(0, 2 ** 16 - 1), st.integers(0, 255)),
                        min_size=1, max_size=3)

    @pytest.mark.parametrize("reader", READERS)
    def test_mutated_inputs_raise_only_btferror(seeds, scratch, reader):
        seed = seeds[reader]
        counts = {"ok": 0, "BTFError": 0}

        @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(st.data())
        def check(data):
            ops = data.draw(_ops_strategy(seed))
            p = apply_ops(seed, ops, scratch)
            try:
                counts[run_guarded(p)] += 1
            finally:
                if os.path.isdir(p):
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    os.remove(p)

        check()
        # the mutations must reach the error paths (not only trivially pass the input)
        assert counts["BTFError"] >= EXAMPLES // 10, counts


# ---------------------------------------------------------------------------
# targeted regressions of what fuzzing found
# ---------------------------------------------------------------------------
def test_guard_reports_foreign_exceptions_hangs_and_allocations(tmp_path, monkeypatch):
    """The guard itself: a foreign exception, a hang and a big allocation are failures."""
    import numpy as np
    p = str(tmp_path / "x.rbtf")
    write_btf(_seed_btf(4, 3, 2, 3), p)
    assert run_guarded(p) == "ok"
    orig = rawbtf.RawBTF._read_view

    def boom(self, i):
        return 1 / 0
    monkeypatch.setattr(rawbtf.RawBTF, "_read_view", boom)
    with pytest.raises(Failure, match="ZeroDivisionError"):
        run_guarded(p)

    def hang(self, i):
        time.sleep(5)
    monkeypatch.setattr(rawbtf.RawBTF, "_read_view", hang)
    t0 = time.perf_counter()
    with pytest.raises(Failure, match="no result within 0.2 s"):
        run_guarded(p, time_limit=0.2)
    assert time.perf_counter() - t0 < 3

    size = [16 << 20]

    def hog(self, i):
        np.ones(size[0], dtype=np.uint8)   # touched
        return orig(self, i)
    monkeypatch.setattr(rawbtf.RawBTF, "_read_view", hog)
    with pytest.raises(Failure, match="allocation peak"):
        run_guarded(p, py_limit=8 << 20)
    if _reset_hwm():
        size[0] = 160 << 20     # larger than any block the allocator kept resident
        with pytest.raises(Failure, match="resident memory grew"):
            run_guarded(p, py_limit=1 << 30, rss_limit=8 << 20)


def _with_header(seed, scratch, **changes):
    version, h, _, blocks = _parse_crc(seed, seed.data)
    h.update(changes)
    data = _build_crc(seed, version, json.dumps(h, sort_keys=True).encode(), blocks)
    fd, p = tempfile.mkstemp(prefix="hdr-", dir=scratch)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return p


@pytest.mark.parametrize("reader,changes,match", [
    ("pwt", {"meta": 0.5}, "header is malformed"),                  # was TypeError
    ("ptm-lrgb", {"meta": 7}, "header is malformed"),
    ("pwt", {"width": float("inf")}, "header is malformed"),        # was OverflowError
    ("rbtf-float16", {"height": float("-inf")}, "header is malformed"),
    ("pwt", {"depth": 1 << 31}, "depth 2147483648 is out of range"),  # was 270 MB, 1.3 s
    ("pwt", {"depth": -3}, "depth -3 is out of range"),
])
def test_found_header_bugs_are_clear_errors(seeds, scratch, reader, changes, match):
    p = _with_header(seeds[reader], scratch, **changes)
    with pytest.raises(BTFError, match=match) as e:
        open_btf(p)
    assert str(e.value).startswith(p)
    assert run_guarded(p, py_limit=4 << 20) == "BTFError"


def test_range_coded_views_that_claim_more_values_than_they_hold_are_refused(seeds, scratch):
    """``fuzz_long --reader pwt-range`` found it: the height grown from 8 to 65536 and a
    periodic band's zero residual (no bits) decoded to 467 MiB from a 40-byte stream; a
    stream now decodes to at most ``MAX_VALUES_PER_BYTE`` values a byte."""
    p = _with_header(seeds["pwt-range"], scratch, height=65536)
    b = open_btf(p)
    with pytest.raises(BTFError, match="values a byte") as e:
        for i in range(b.n_views):
            b.kind.packets(i)
    b.close()
    assert str(e.value).startswith(p) and "\n" not in str(e.value)
    assert run_guarded(p) == "BTFError"


def test_zip_entry_without_a_name_is_a_clear_error(scratch):
    """A corrupt central directory can give an entry an empty name (was IndexError)."""
    data = bytearray(_zip_bytes([("tl000 pl000 tv000 pv000.png", b"x" * 10)]))
    cd = data.rfind(b"PK\x01\x02")
    n, _, c = struct.unpack_from("<HHH", data, cd + 28)
    struct.pack_into("<H", data, cd + 28, 0)           # no name: its bytes become the comment
    struct.pack_into("<H", data, cd + 32, n + c)
    fd, p = tempfile.mkstemp(prefix="noname-", suffix=".zip", dir=scratch)
    with os.fdopen(fd, "wb") as f:
        f.write(bytes(data))
    with pytest.raises(BTFError, match="holds no images named with the UBO pattern"):
        open_btf(p)


def test_pwt_that_claims_a_huge_image_is_refused(seeds, scratch):
    """Header and blocks mutated together: every subband pruned, 16384 x 16384 texels.

    A few hundred bytes would make the decoder ask Dr.Jit for 4.8e9 values (was a
    RuntimeError); the reader refuses sizes beyond one array's 2^32 values up front.
    """
    seed = seeds["pwt"]
    version, h, _, blocks = _parse_crc(seed, seed.data)
    h.update(width=1 << 14, height=1 << 14)
    pruned = kinds.pwt_block(bytes([0xFF]) * (3 * 4 ** h["depth"]), b"")
    data = _build_crc(seed, version, json.dumps(h).encode(), [pruned] * len(blocks))
    fd, p = tempfile.mkstemp(prefix="huge-", dir=scratch)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    with pytest.raises(BTFError, match="more than the 2.32 values one array can hold"):
        open_btf(p)
    assert run_guarded(p, py_limit=4 << 20, rss_limit=32 << 20) == "BTFError"


def _patched_zip(seeds, scratch, offset_in_cd, fmt, value):
    data = bytearray(seeds["zip"].data)
    cd = data.find(b"PK\x01\x02")
    struct.pack_into(fmt, data, cd + offset_in_cd, value)
    fd, p = tempfile.mkstemp(prefix="cd-", suffix=".zip", dir=scratch)
    with os.fdopen(fd, "wb") as f:
        f.write(bytes(data))
    return p


def test_zip_directory_size_beyond_the_archive_is_refused_before_reading(seeds, scratch):
    """A flipped high bit of a member's compressed size made zipfile allocate 1-2 GiB
    (the whole claimed size, up front) -- and the decode then succeeded on junk."""
    p = _patched_zip(seeds, scratch, 20, "<I", (1 << 31) + 650)
    with pytest.raises(BTFError, match="claims 2147484298 bytes at offset 0, beyond"):
        open_btf(p)
    assert run_guarded(p, py_limit=8 << 20) == "BTFError"


def test_zip_of_an_unknown_version_is_a_clear_error(seeds, scratch):
    """"Version needed to extract" 255 made zipfile raise NotImplementedError."""
    p = _patched_zip(seeds, scratch, 6, "<H", 255)
    with pytest.raises(BTFError, match=r"not a readable zip archive \(zip file version 25.5\)"):
        open_btf(p)


def test_exr_attribute_size_beyond_the_image_is_refused_before_decoding(seeds, scratch):
    """One flipped byte in an EXR attribute's size made OpenEXR allocate ~2 GiB."""
    name, data = next(m for m in seeds["folder"].members if m[0].endswith(".exr"))
    k = data.find(b"generatedBy\0string\0") + len(b"generatedBy\0string\0")
    bad = data[:k + 3] + b"|" + data[k + 4:]            # size 0x15 -> 0x7C000015
    from pwt_mitsuba.formats.images import decode_image
    with pytest.raises(BTFError, match="attribute b'generatedBy' claims 2080374805 bytes"):
        decode_image(bad, path="set", member=name)
    assert decode_image(data).shape == (3, 4, 3)


# ---------------------------------------------------------------------------
# hostile inputs (issue 15): crafted files under 1 MB that claim gigabytes
# ---------------------------------------------------------------------------
def _write(folder, name, data):
    p = os.path.join(folder, name)
    with open(p, "wb") as f:
        f.write(data)
    return p


def _png_header(w, h):
    """A PNG whose IHDR says w x h (RGB, 8 bit), one tiny IDAT, IEND."""
    def chunk(t, b):
        return struct.pack(">I", len(b)) + t + b + struct.pack(">I", zlib.crc32(t + b))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def _jpeg_header(w, h):
    """A JPEG whose frame header (SOF0) says w x h; a scan of a few bytes, EOI."""
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, h, w, 3) + bytes(
        [1, 0x11, 0, 2, 0x11, 0, 3, 0x11, 0])
    return b"\xff\xd8" + sof + b"\xff\xda" + struct.pack(">H", 12) + bytes(10) + b"\0" * 64 \
        + b"\xff\xd9"


def _zip_with(members, method=zipfile.ZIP_STORED):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members:
            info = zipfile.ZipInfo(name, date_time=(2003, 1, 1, 0, 0, 0))
            info.compress_type = method
            zf.writestr(info, data)
    return buf.getvalue()


def _a_pwt_lzma_bomb(seeds, folder):
    """A ``.pwt`` view block (LZMA2) expanding to 64 MiB (the header allows ~1 KB)."""
    seed = seeds["pwt"]
    version, _, text, blocks = _parse_crc(seed, seed.data)
    import lzma
    bomb = lzma.compress(b"\0" * (64 << 20), format=lzma.FORMAT_RAW,
                         filters=[{"id": lzma.FILTER_LZMA2, "preset": 1, "lc": 0, "lp": 0,
                                   "pb": 0}])
    return _write(folder, "lzma-bomb.pwt", _build_crc(seed, version, text, [bomb] + blocks[1:]))


def _a_pwt_header_bomb(seeds, folder):
    """A zlib header expanding to 1 GiB of JSON (spaces)."""
    z = zlib.compressobj(9)
    parts = [z.compress(b'{"kind": "pwt"')]
    chunk = b" " * (1 << 20)
    parts += [z.compress(chunk) for _ in range(1024)]
    parts.append(z.compress(b"}") + z.flush())
    seed = seeds["pwt"]
    hb = b"".join(parts)
    return _write(folder, "header-bomb.pwt", seed.magic + struct.pack("<II", 2, len(hb)) + hb
                  + struct.pack("<I", zlib.crc32(hb)) + struct.pack("<I", zlib.crc32(b"")))


def _a_pwt_huge_texels(seeds, folder):
    """32768 x 32768 texels, one light, every subband pruned: 301 bytes."""
    d = Directions((0.0,), (0.0,))
    h = kinds.pwt_header(name="huge", width=1 << 15, height=1 << 15, view_dirs=d, light_dirs=d,
                           wavelet="haar", depth=0, max_degree=0, basis=[[1.0]], shells=[1],
                           step=1.0, subband_scale=[1.0], bits=8)
    p = os.path.join(folder, "huge-texels.pwt")
    pwtfile.write_pwt(p, h, [kinds.pwt_block(bytes([0xFF] * 3), b"")])
    return p


def _a_pwt_many_lights(seeds, folder, n=5_000_000):
    """A header listing ``n`` light directions (5 M: ~30 MB of JSON, 100 KB compressed)."""
    seed = seeds["pwt"]
    version, h, _, blocks = _parse_crc(seed, seed.data)
    h["light_dirs"] = "@LIGHTS@"
    lists = (b'{"theta": [' + b"10.0, " * (n - 1) + b'10.0], "phi": ['
             + b"0.0, " * (n - 1) + b"0.0]}")
    text = json.dumps(h).encode().replace(b'"@LIGHTS@"', lists)
    return _write(folder, f"lights-{n}.pwt", _build_crc(seed, version, text, blocks))


def _nested(depth=100_000):
    return b"[" * depth + b"]" * depth


def _a_pwt_nested_json(seeds, folder):
    seed = seeds["pwt"]
    version, _, _, blocks = _parse_crc(seed, seed.data)
    return _write(folder, "nested.pwt", _build_crc(seed, version, _nested(), blocks))


def _a_rbtf_nested_json(seeds, folder):
    seed = seeds["rbtf-float16"]
    version, h, _, blocks = _parse_crc(seed, seed.data)
    h["meta"] = json.loads(b'{"a": ' + b"[" * 500 + b"]" * 500 + b"}")
    return _write(folder, "nested.rbtf", _build_crc(seed, version, json.dumps(h).encode(), blocks))


def _a_pwt_negative_count(seeds, folder):
    seed = seeds["pca"]
    version, h, _, blocks = _parse_crc(seed, seed.data)
    h["components"] = -3
    return _write(folder, "negative.pwt", _build_crc(seed, version, json.dumps(h).encode(), blocks))


def _dfmf(n_lights, w, h, k=1):
    from test_ubo2014 import meta_block
    views = [(0.0, 0.0)]
    lights = [(0.1 * (i % 15), 0.01 * i) for i in range(n_lights)]
    b = struct.pack("<I", 1) + struct.pack("<ffI", 0.0, 0.0, n_lights)
    b += b"".join(struct.pack("<ff", t, p) for t, p in lights)
    body = struct.pack("<Ii3f9f", k, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1)
    chan = struct.pack("<BIII", 2, k, len(views) * n_lights, w * h)
    return b"!DFMF08FCR" + meta_block() + b + struct.pack("<III", w, h, 0) + body + chan


def _a_dfmf_huge_view(seeds, folder):
    """2048 lights x 256 x 256 texels: a 1.6 GB view from a 17 KB file."""
    return _write(folder, "huge-view.btf", _dfmf(2048, 256, 256))


def _a_dfmf_many_lights(seeds, folder):
    return _write(folder, "many-lights.btf", _dfmf(24000, 256, 256))


def _a_dfmf_negative_k(seeds, folder):
    """K = -1 as a signed 32-bit field (0xFFFFFFFF)."""
    return _write(folder, "negative-k.btf", _dfmf(3, 2, 2, k=0xFFFFFFFF))


def _a_zip_bzip2(seeds, folder):
    name, data = seeds["zip"].members[0]
    return _write(folder, "bzip2.zip", _zip_with([(name, data)], zipfile.ZIP_BZIP2))


def _a_zip_lzma(seeds, folder):
    name, data = seeds["zip"].members[0]
    return _write(folder, "lzma.zip", _zip_with([(name, data)], zipfile.ZIP_LZMA))


def _a_zip_huge_png(seeds, folder):
    return _write(folder, "huge-png.zip",
                  _zip_with([("tl000 pl000 tv000 pv000.png", _png_header(16384, 16384))]))


def _a_zip_huge_jpeg(seeds, folder):
    return _write(folder, "huge-jpeg.zip",
                  _zip_with([("tl000 pl000 tv000 pv000.jpg", _jpeg_header(16384, 16384))]))


def _a_folder_huge_png(seeds, folder):
    root = os.path.join(folder, "huge-png-set")
    os.makedirs(root, exist_ok=True)
    _write(root, "tl000 pl000 tv000 pv000.png", _png_header(16384, 16384))
    return root


def _a_folder_fifo(seeds, folder):
    root = os.path.join(folder, "fifo-set")
    os.makedirs(root, exist_ok=True)
    for name, data in seeds["folder"].members[1:]:
        p = _safe_member_path(root, name)
        os.makedirs(os.path.dirname(p), exist_ok=True)
        _write(os.path.dirname(p), os.path.basename(p), data)
    p = _safe_member_path(root, seeds["folder"].members[0][0])
    os.makedirs(os.path.dirname(p), exist_ok=True)
    os.mkfifo(p)
    return root


def _a_zip_many_members(seeds, folder, n=5000):
    """``n`` members, each its own view and light (n x n pairs, n listed)."""
    names = [f"tl{i % 90:03d} pl{i // 90:03d} tv{i % 90:03d} pv{i // 90:03d}.png"
             for i in range(n)]
    return _write(folder, f"members-{n}.zip", _zip_with([(m, b"x") for m in names]))


def _a_file_fifo(seeds, folder):
    """A FIFO given as the BTF file itself (opening it to sniff would block)."""
    p = os.path.join(folder, "fifo.pwt")
    os.mkfifo(p)
    return p


#: attack class -> (generator(seeds, folder) -> path, what the error must mention)
ATTACKS = {
    "pwt-lzma-bomb": (_a_pwt_lzma_bomb, "view 0 block expands to more than"),
    "pwt-header-bomb": (_a_pwt_header_bomb, "header expands to more than"),
    "pwt-huge-texels": (_a_pwt_huge_texels, "needs 12884901888 bytes"),
    "pwt-many-lights": (_a_pwt_many_lights, "header expands to more than 16777216 bytes"),
    "pwt-5000-lights": (lambda s, f: _a_pwt_many_lights(s, f, 5000),
                        "light_dirs.theta: 5000 directions, more than the 4096"),
    "pwt-30000-lights": (lambda s, f: _a_pwt_many_lights(s, f, 30000),
                         "light_dirs.theta: 30000 directions, more than the 4096"),
    "pwt-nested-json": (_a_pwt_nested_json, "nested more than 32 levels"),
    "rbtf-nested-json": (_a_rbtf_nested_json, "nested more than 32 levels"),
    "pwt-negative-count": (_a_pwt_negative_count, "components -3 is out of range"),
    "dfmf-huge-view": (_a_dfmf_huge_view, "2048 lights x 256 x 256 texels"),
    "dfmf-many-lights": (_a_dfmf_many_lights, "24000 directions"),
    "dfmf-negative-k": (_a_dfmf_negative_k, "4294967295 components"),
    "zip-bzip2": (_a_zip_bzip2, r"method 12 \(bzip2\)"),
    "zip-lzma": (_a_zip_lzma, r"method 14 \(LZMA\)"),
    "zip-huge-png": (_a_zip_huge_png, "16384 x 16384"),
    "zip-huge-jpeg": (_a_zip_huge_jpeg, "16384 x 16384"),
    "folder-huge-png": (_a_folder_huge_png, "16384 x 16384"),
    "folder-fifo": (_a_folder_fifo, "is not a regular file"),
    "file-fifo": (_a_file_fifo, "is not a regular file"),
    "zip-many-members": (_a_zip_many_members, "5000 directions"),
}


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_hostile_input_is_a_fast_clear_error(seeds, scratch, attack):
    """Each attack class: a BTFError naming the file and the field, within seconds and
    without the allocation the file claims (run_guarded: 384 MiB RSS growth at most)."""
    import re
    gen, match = ATTACKS[attack]
    p = gen(seeds, tempfile.mkdtemp(prefix=attack + "-", dir=scratch))
    assert os.path.getsize(p) < 1 << 20 or os.path.isdir(p)
    t0 = time.perf_counter()
    with pytest.raises(BTFError) as e:
        _exercise(p)                   # open and decode every view
    assert time.perf_counter() - t0 < 10
    assert str(e.value).startswith(p), str(e.value)
    assert re.search(match, str(e.value)), str(e.value)
    assert run_guarded(p, time_limit=20, py_limit=64 << 20) == "BTFError"


def test_missing_pairs_of_a_large_sparse_set_are_counted_in_linear_time(seeds, scratch):
    """3000 members, each its own view and light: 9 M pairs, 8,997,000 missing; the
    message gives the count and the first five, found without listing them all."""
    p = _a_zip_many_members(seeds, scratch, n=3000)
    t0 = time.perf_counter()
    with pytest.raises(BTFError, match=r"8997000 image\(s\) missing of the 3000 views x "
                                       r"3000 lights = 9000000: tl000 pl001 tv000 pv000, "
                                       r".* and 8996995 more$"):
        open_btf(p)
    assert time.perf_counter() - t0 < 10


def test_hostile_inputs_under_an_address_space_cap(seeds, scratch):
    """A few attack classes in a child process limited to 2 GiB of address space beyond its
    imports (RLIMIT_AS): each must end in BTFError there too, not MemoryError or a crash."""
    names = ["pwt-lzma-bomb", "pwt-header-bomb", "pwt-huge-texels", "zip-huge-png",
             "dfmf-huge-view"]
    paths = [ATTACKS[a][0](seeds, tempfile.mkdtemp(prefix=a + "-", dir=scratch)) for a in names]
    r = run_capped("for p in sys.argv[1:]:\n"
                   "    try:\n"
                   "        b = open_btf(p)\n"
                   "        [b.view(i) for i in range(b.n_views)]\n"
                   "        print('OPENED', p)\n"
                   "    except BTFError as e:\n"
                   "        print('BTFError', e)\n", *paths,
                   imports="from pwt_mitsuba.formats import open_btf\n"
                           "from pwt_mitsuba.errors import BTFError\n")
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [l for l in r.stdout.splitlines() if l.startswith(("BTFError", "OPENED"))]
    assert len(lines) == len(paths) and all(l.startswith("BTFError") for l in lines), r.stdout


def run_capped(code: str, *args, imports: str = "", cap: int = 2 << 30, timeout: float = 120):
    """Run ``code`` (argv: ``args``) in a child Python whose address space (RLIMIT_AS) is
    capped at ``cap`` bytes beyond what it maps after ``imports`` (Dr.Jit, Mitsuba and the
    LLVM JIT reserve address space when loaded).  A segfault or an allocation failure
    shows as a non-zero ``returncode`` of the returned ``CompletedProcess``, never as a
    dead pytest.  Skips when the JIT cannot start under the cap."""
    import subprocess
    script = ("import resource, sys\n" + imports +
              "_vm = int(open('/proc/self/statm').read().split()[0]) * resource.getpagesize()\n"
              f"resource.setrlimit(resource.RLIMIT_AS, (_vm + {int(cap)},) * 2)\n" + code)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                       text=True, env=env, timeout=timeout)
    if r.returncode != 0 and "LLVM" in r.stderr:     # the JIT could not start under the cap
        pytest.skip("Dr.Jit cannot start under an address-space cap here")
    return r
