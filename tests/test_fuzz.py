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

from pwt_mitsuba import compute as C
from pwt_mitsuba import pwtfile
from pwt_mitsuba.btf import FunctionBTF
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
    (hlen,) = struct.unpack_from("<I", data, 12)
    return Seed(name, data, hot=((8, 16 + hlen + 4 + 20 * 4),), container="crc", magic=magic,
                zlib_header=zlib_header)


def _members_of_zip(path):
    with zipfile.ZipFile(path) as z:
        return [(i.filename, z.read(i)) for i in z.infolist()]


def build_seeds(folder) -> dict:
    """Write one small valid input per reader into ``folder``; returns {reader: Seed}."""
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    from encoder.pwt_encode import Target, encode_pwt
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    os.makedirs(folder, exist_ok=True)
    b = _seed_btf()
    seeds = {}
    p = os.path.join(folder, "seed-pwt.pwt")
    encode_pwt(b, p, target=Target("ratio", 0.5), depth=1, max_degree=2, progress=False)
    seeds["pwt"] = _crc_seed("pwt", p, pwtfile.MAGIC, True)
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
READERS = ("pwt", "ptm-rgb", "ptm-lrgb", "pca", "rbtf-float16", "rbtf-float32", "dfmf", "fmf",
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
    (version, hlen) = struct.unpack_from("<II", data, 8)
    hb = data[16:16 + hlen]
    text = zlib.decompress(hb) if seed.zlib_header else hb
    h = json.loads(text.decode("utf-8"))
    nv = len(h["view_dirs"]["theta"])
    t0 = 16 + hlen + 4
    blocks = []
    for i in range(nv):
        off, n, _ = struct.unpack_from("<QQI", data, t0 + 20 * i)
        blocks.append(data[off:off + n])
    return version, h, text, blocks


def _build_crc(seed, version, text, blocks):
    hb = zlib.compress(text, 9) if seed.zlib_header else text
    out = [seed.magic, struct.pack("<II", version, len(hb)), hb, struct.pack("<I", zlib.crc32(hb))]
    off = 16 + len(hb) + 4 + 20 * len(blocks) + 4
    table = b""
    for b in blocks:
        table += struct.pack("<QQI", off, len(b), zlib.crc32(b))
        off += len(b)
    out += [table, struct.pack("<I", zlib.crc32(table))] + list(blocks)
    return b"".join(out)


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
    pruned = pwtfile.pwt_block(bytes([0xFF]) * (3 * 4 ** h["depth"]), b"")
    data = _build_crc(seed, version, json.dumps(h).encode(), [pruned] * len(blocks))
    fd, p = tempfile.mkstemp(prefix="huge-", dir=scratch)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    with pytest.raises(BTFError, match="exceeds the 2.32 values one array can hold|"
                                       "exceed the 2.32 values"):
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
