"""Memory checks the BSDFs run before allocating their render data.

:func:`available_bytes` is what this process may still allocate: the
kernel's ``MemAvailable`` (``/proc/meminfo``) and, when set, the address-space
limit ``RLIMIT_AS`` less what the process already maps.  :func:`check_store`
refuses, in one :class:`~pwt_mitsuba.errors.BTFError` line naming the file, a
store that would not fit in it or whose largest array would pass Dr.Jit's
limit of 2^32 elements per array -- computed from the header fields, before
anything is allocated, so a file claiming absurd sizes is an error rather
than a crash.

Example
-------
>>> available_bytes() > 0
True
>>> check_store("x.pwt", 1024, [256])     # fits: returns None
"""

from __future__ import annotations

import os

from ..errors import BTFError

__all__ = ["available_bytes", "check_store", "MAX_ARRAY_ELEMENTS", "format_bytes"]

#: Dr.Jit arrays hold fewer than 2^32 elements (32-bit sizes and indices)
MAX_ARRAY_ELEMENTS = (1 << 32) - 1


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
    """Bytes this process can still allocate (``None`` when nothing says)."""
    vals = [v for v in (_meminfo_available(), _address_space_left()) if v is not None]
    return min(vals) if vals else None


def format_bytes(n: int) -> str:
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.1f} {unit} ({n} bytes)"
    return f"{n} bytes"


def check_store(path, nbytes: int, elements, what: str = "render data",
                remedy: str = "") -> None:
    """Raise :class:`BTFError` when ``nbytes`` exceed :func:`available_bytes` or an
    array of ``elements`` (one count per array to allocate) passes
    :data:`MAX_ARRAY_ELEMENTS`.  ``remedy`` is appended to the message."""
    tail = f"; {remedy}" if remedy else ""
    big = max(elements, default=0)
    if big > MAX_ARRAY_ELEMENTS:
        raise BTFError(path, f"the {what} needs an array of {big} elements, more than Dr.Jit's "
                             f"limit of 2^32 - 1 per array ({format_bytes(nbytes)} in all){tail}")
    avail = available_bytes()
    if avail is not None and nbytes > avail:
        raise BTFError(path, f"the {what} needs {format_bytes(nbytes)}, but only "
                             f"{format_bytes(avail)} of memory is available{tail}")
