"""Limits every reader checks before it allocates what a file's header claims.

A file of a few hundred bytes can claim a 32768 x 32768 image, five million
light directions or a gigabyte of decompressed data.  The readers compute the
bytes (or values) such a claim would need from the header fields alone and
check them here, *before* allocating, so that hostile or careless input ends
in one :class:`~pwt_mitsuba.errors.BTFError` naming the file, the field and
the bytes -- never in a ``MemoryError``, a segfault inside Dr.Jit or a hang.

The limits and why:

``MAX_ELEMENTS`` (2^32 - 1)
    values one Dr.Jit array can index (32-bit sizes); larger asks crash it.
``MAX_VIEW_BYTES`` (512 MiB)
    one decoded view, float32 ``[lights, H, W, 3]`` (or any one decode
    tensor of a view).  A full-resolution UBO2014 view (151 lights, 400 x 400
    texels) is 290 MB, a 512 x 512 one 475 MB; decoding peaks at about 3 x
    the view (stacking, conversion, output), so this keeps one view under
    about 1.6 GB of memory.
``MAX_DIRECTIONS`` (4096)
    views or lights one file may list: the largest measured sets are UBO2014's
    151 (22801 images); 4096 is 27 x that and keeps every per-direction table
    and interpolation structure small.  The triangulation
    (:mod:`~pwt_mitsuba.delaunay`, :class:`~pwt_mitsuba.dirmap.DirectionMap`)
    accepts the same number.
``MAX_HEADER_BYTES`` (16 MiB)
    a JSON header (``.pwt`` after zlib, ``.rbtf``); real headers are a few
    kilobytes to a few hundred (4096 directions take ~200 KB).
``MAX_JSON_DEPTH`` (32)
    nesting of a JSON header; the formats use at most 4 levels, ``meta`` a few
    more.
``MAX_IMAGE_PIXELS`` (2^26, 8192 x 8192)
    one member image of an image set (checked from its header before it is
    decoded); UBO2003 / ATRIUM images are 256 x 256 to 800 x 800.

The BSDFs check their render stores with :func:`check_store`: the bytes the
store would need, computed from the header fields before anything is
allocated, against :func:`available_bytes` (the kernel's ``MemAvailable``
and, when set, what ``RLIMIT_AS`` leaves), and its largest array against
``MAX_ELEMENTS``.

Example
-------
>>> check_alloc("x.pwt", "view 0", 3 << 30)
Traceback (most recent call last):
...
pwt_mitsuba.errors.BTFError: x.pwt: view 0 needs 3221225472 bytes (3 GiB), more than the 536870912 bytes (512 MiB) allowed
>>> load_json(None, "header", b'{"a": [1, 2]}')
{'a': [1, 2]}
>>> available_bytes() > 0
True
>>> check_store("x.pwt", 1024, [256])     # fits: returns None
"""

from __future__ import annotations

import json
import lzma
import os
import stat
import zlib

from .errors import BTFError

__all__ = ["MAX_ELEMENTS", "MAX_VIEW_BYTES", "MAX_DIRECTIONS", "MAX_HEADER_BYTES",
           "MAX_JSON_DEPTH", "MAX_IMAGE_PIXELS", "check_alloc", "check_elements",
           "check_int", "check_directions", "check_regular_file", "zlib_bounded",
           "lzma_bounded", "load_json", "json_depth", "check_number", "json_directions", "json_direction_tables", "check_view",
           "available_bytes", "check_store", "format_bytes"]

MAX_ELEMENTS = (1 << 32) - 1
MAX_VIEW_BYTES = 1 << 29
MAX_DIRECTIONS = 4096
MAX_HEADER_BYTES = 16 << 20
MAX_JSON_DEPTH = 32
MAX_IMAGE_PIXELS = 1 << 26


def _human(n: int) -> str:
    for unit, shift in (("TiB", 40), ("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift:
            v = n / (1 << shift)
            return f"{v:.1f} {unit}" if v < 100 and v != int(v) else f"{v:.0f} {unit}"
    return f"{n} B"


def format_bytes(n: int) -> str:
    """``"1.5 KiB (1536 bytes)"``; below a KiB just ``"1000 bytes"``."""
    return f"{_human(n)} ({n} bytes)" if n >= 1 << 10 else f"{n} bytes"


def check_alloc(path, what: str, nbytes: int, limit: int = MAX_VIEW_BYTES) -> int:
    """Refuse an allocation of ``nbytes`` (computed from header fields) above ``limit``.

    ``what`` names the field(s) the size comes from, e.g. ``"view of 2048 lights x
    256 x 256 texels"``.  Returns ``nbytes``.
    """
    nbytes = int(nbytes)
    if nbytes < 0:
        raise BTFError(path, f"{what} gives a negative size ({nbytes} bytes)")
    if nbytes > limit:
        raise BTFError(path, f"{what} needs {nbytes} bytes ({_human(nbytes)}), more than "
                             f"the {limit} bytes ({_human(limit)}) allowed")
    return nbytes


def check_elements(path, what: str, count: int, limit: int = MAX_ELEMENTS) -> int:
    """Refuse an array of ``count`` values beyond what one Dr.Jit array can hold."""
    count = int(count)
    if count > limit:
        raise BTFError(path, f"{what} has {count} values, more than the 2^32 values one "
                             f"array can hold")
    return count


def check_int(path, field: str, value, lo: int = 0, hi: int | None = None) -> int:
    """A header integer: an ``int`` (not bool, float or string) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise BTFError(path, f"header is malformed: field {field} must be an integer, not "
                             f"{type(value).__name__} {value!r:.40}")
    if value < lo or (hi is not None and value > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise BTFError(path, f"header field {field} {value} is out of range {rng}")
    return value


def check_directions(path, what: str, n: int, limit: int = MAX_DIRECTIONS) -> int:
    """Refuse more than ``limit`` view or light directions (checked before any O(n) work)."""
    n = int(n)
    if n > limit:
        raise BTFError(path, f"{what}: {n} directions, more than the {limit} this reader "
                             f"accepts (measured BTFs have at most 151)")
    return n


def check_regular_file(path, what: str | None = None, *, report=None) -> os.stat_result:
    """``os.stat`` the file and refuse anything but a regular file (a FIFO, device or
    socket would block or never end when read).  ``report`` is the path errors name
    (default ``path``); ``what`` describes the file in the message."""
    report = path if report is None else report
    where = f"{what}: " if what else ""
    try:
        st = os.stat(path)
    except OSError as e:
        raise BTFError(report, f"{where}cannot open: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise BTFError(report, f"{where}is not a regular file (a FIFO, device, socket or "
                               f"folder); refusing to read it")
    return st


def zlib_bounded(path, what: str, data: bytes, size: int | None = None, *,
                 limit: int = MAX_HEADER_BYTES) -> bytes:
    """Decompress a zlib stream that must expand to exactly ``size`` bytes (or, with
    ``size=None``, to at most ``limit``), never producing more than that."""
    cap = limit if size is None else size
    d = zlib.decompressobj()
    try:
        out = d.decompress(data, cap + 1)
    except zlib.error as e:
        raise BTFError(path, f"{what} cannot be decompressed ({e})") from None
    if len(out) > cap or (d.unconsumed_tail and not d.eof):
        raise BTFError(path, f"{what} expands to more than {cap} bytes"
                             + (" (the size its header implies)" if size is not None else
                                f" ({_human(cap)}, the limit)"))
    if not d.eof:
        raise BTFError(path, f"{what} is truncated (compressed stream does not end)")
    if d.unused_data:
        raise BTFError(path, f"{what} has {len(d.unused_data)} bytes after its compressed "
                             f"stream")
    if size is not None and len(out) != size:
        raise BTFError(path, f"{what} expands to {len(out)} bytes, expected {size}")
    return out


def lzma_bounded(path, what: str, data: bytes, max_size: int, **kw) -> bytes:
    """Decompress an LZMA stream (``kw``: ``format``, ``filters``) to at most
    ``max_size`` bytes; the stream must end and be consumed completely."""
    d = lzma.LZMADecompressor(**kw)
    try:
        out = d.decompress(data, max_size + 1)
    except lzma.LZMAError as e:
        raise BTFError(path, f"{what} cannot be decompressed ({e})") from None
    if len(out) > max_size:
        raise BTFError(path, f"{what} expands to more than {max_size} bytes, the most "
                             f"its header allows")
    if not d.eof:
        raise BTFError(path, f"{what} is truncated (compressed stream does not end)")
    if d.unused_data:
        raise BTFError(path, f"{what} has {len(d.unused_data)} bytes after its compressed "
                             f"stream")
    return out


def json_depth(obj, limit: int = MAX_JSON_DEPTH) -> int:
    """Nesting depth of a parsed JSON value (iterative; stops counting past ``limit``)."""
    deepest = 0
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (list, dict)):
            deepest = max(deepest, d)
            if d > limit:
                return d
            stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return deepest


def load_json(path, what: str, raw: bytes, *, max_depth: int = MAX_JSON_DEPTH,
              limit: int = MAX_HEADER_BYTES):
    """Parse a UTF-8 JSON header of at most ``limit`` bytes and ``max_depth`` levels."""
    if len(raw) > limit:
        raise BTFError(path, f"{what} is {len(raw)} bytes, more than the {limit} "
                             f"({_human(limit)}) allowed")
    try:
        obj = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise BTFError(path, f"{what} is nested more than {max_depth} levels deep") from None
    except (ValueError, UnicodeError) as e:
        raise BTFError(path, f"{what} is malformed ({e})") from None
    if json_depth(obj, max_depth) > max_depth:
        raise BTFError(path, f"{what} is nested more than {max_depth} levels deep")
    return obj


def check_number(path, field: str, value) -> float:
    """A header number: ``int`` or ``float`` (not bool, string or null), returned as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BTFError(path, f"header is malformed: field {field} must be a number, not "
                             f"{type(value).__name__} {value!r:.40}")
    try:
        return float(value)
    except OverflowError:
        raise BTFError(path, f"header field {field} = {value} is out of range") from None


def json_directions(path, field: str, obj) -> tuple:
    """A JSON direction table ``{"theta": [...], "phi": [...]}`` -> (thetas, phis), checked:
    an object of two equally long lists of numbers, at most ``MAX_DIRECTIONS`` long."""
    if not isinstance(obj, dict):
        raise BTFError(path, f"header is malformed: field {field} must be an object with "
                             f"theta and phi lists, not {type(obj).__name__}")
    out = []
    for key in ("theta", "phi"):
        v = obj.get(key)
        if not isinstance(v, list):
            raise BTFError(path, f"header is malformed: field {field}.{key} must be a list "
                                 f"of numbers, not {type(v).__name__}")
        check_directions(path, f"header field {field}.{key}", len(v))
        out.append(tuple(check_number(path, f"{field}.{key}[{i}]", x)
                         for i, x in enumerate(v)))
    if len(out[0]) != len(out[1]):
        raise BTFError(path, f"direction table has {len(out[0])} thetas but "
                             f"{len(out[1])} phis (header field {field})")
    return out[0], out[1]


def json_direction_tables(path, header: dict):
    """The ``view_dirs`` and ``light_dirs`` tables of a JSON header, checked
    (:func:`json_directions`): ``(views, lights)`` as :class:`~pwt_mitsuba.directions.Directions`."""
    from .directions import Directions
    try:
        return tuple(Directions(*json_directions(path, f, header[f]))
                     for f in ("view_dirs", "light_dirs"))
    except BTFError as e:
        raise BTFError(path, e.problem) from None


def check_view(path, n_lights: int, width: int, height: int, what: str = "texels"):
    """One decoded view -- float32 RGB ``[n_lights, height, width, 3]`` -- within Dr.Jit's
    element limit and the decode limit (:func:`check_elements`, :func:`check_alloc`);
    ``what`` names the image elements in the message (texels, pixels of a member)."""
    desc = f"{n_lights} lights x {width} x {height} {what}"
    check_elements(path, f"a view of {desc}", n_lights * width * height * 3)
    check_alloc(path, f"one decoded view ({desc}, float32 RGB)", n_lights * width * height * 12)



# -- memory the process may still allocate (render stores) ------------------------

def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo", "r", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _address_space_left() -> int | None:
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY or soft < 0:
        return None
    used = 0
    try:
        with open("/proc/self/statm", "r", encoding="ascii") as f:
            used = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        pass
    return max(soft - used, 0)


def available_bytes() -> int | None:
    """Bytes this process can still allocate: the kernel's ``MemAvailable`` and, when
    set, the ``RLIMIT_AS`` address space less what is mapped (``None`` when neither
    can be read)."""
    vals = [v for v in (_meminfo_available(), _address_space_left()) if v is not None]
    return min(vals) if vals else None


def check_store(path, nbytes: int, elements, what: str = "render data",
                remedy: str = "") -> None:
    """Refuse a render store of ``nbytes`` that exceeds :func:`available_bytes`, or one
    whose largest array (``elements``: one count per array to allocate) passes
    :data:`MAX_ELEMENTS`.  ``remedy`` is appended to the message."""
    tail = f"; {remedy}" if remedy else ""
    big = max(elements, default=0)
    if big > MAX_ELEMENTS:
        raise BTFError(path, f"the {what} needs an array of {big} elements, more than Dr.Jit's "
                             f"limit of 2^32 - 1 per array ({format_bytes(nbytes)} in all){tail}")
    avail = available_bytes()
    if avail is not None and nbytes > avail:
        raise BTFError(path, f"the {what} needs {format_bytes(nbytes)}, but only "
                             f"{format_bytes(avail)} of memory is available{tail}")
