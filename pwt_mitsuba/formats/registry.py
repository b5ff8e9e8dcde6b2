"""The table of BTF file formats, and content-based format detection.

Each format module registers a :class:`Format`: a name, file extensions, a
``sniff`` test on the file's first bytes (or on a folder), an ``open``
function returning a :class:`~pwt_mitsuba.btf.BTF`, and optionally a
``write`` function.  :func:`detect` picks a reader by content first and falls
back to the extension only for formats without a signature.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, Optional

from ..errors import BTFError
from ..limits import check_regular_file

__all__ = ["Format", "register", "formats", "detect", "by_name", "for_output", "HEAD_BYTES"]

HEAD_BYTES = 64


@dataclass(frozen=True)
class Format:
    """One on-disk BTF format.

    Attributes
    ----------
    name : str
        Short name, as shown by ``pwt-info`` and accepted by ``--format``.
    extensions : tuple of str
        Lower-case output extensions (with dot); ``()`` for folders.
    sniff : callable(path, head) -> bool
        True when the file (``head`` = its first ``HEAD_BYTES`` bytes, or
        ``None`` for a folder) is of this format.
    open : callable(path) -> BTF
    write : callable(btf, path, **options) or None
    is_dir : bool
        True for folder formats.
    description : str
    """

    name: str
    extensions: tuple
    sniff: Callable
    open: Callable
    write: Optional[Callable] = None
    is_dir: bool = False
    description: str = ""
    write_options: tuple = field(default=())


_FORMATS: list = []


def register(fmt: Format) -> Format:
    """Add a format to the table (idempotent by name)."""
    for i, f in enumerate(_FORMATS):
        if f.name == fmt.name:
            _FORMATS[i] = fmt
            return fmt
    _FORMATS.append(fmt)
    return fmt


def formats() -> list:
    """All registered formats."""
    return list(_FORMATS)


def by_name(name: str) -> Format:
    for f in _FORMATS:
        if f.name == name:
            return f
    raise BTFError(None, f"unknown format {name!r}; known: {', '.join(f.name for f in _FORMATS)}")


def detect(path) -> Format:
    """Identify the format of an existing file or folder by its content."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise BTFError(path, "no such file or folder")
    if os.path.isdir(path):
        for f in _FORMATS:
            if f.is_dir and f.sniff(path, None):
                return f
        raise BTFError(path, "folder holds no BTF images named with the UBO pattern "
                             "(... tlTTT plPPP tvTTT pvPPP.ext)")
    check_regular_file(path)        # a FIFO or device would block the read below
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
    except OSError as e:
        raise BTFError(path, f"cannot read: {e.strerror or e}") from None
    if not head:
        raise BTFError(path, "file is empty")
    for f in _FORMATS:
        if not f.is_dir and f.sniff(path, head):
            return f
    raise BTFError(path, f"unrecognised BTF format (first bytes {head[:12]!r})")


def for_output(path, format_name: str | None = None) -> Format:
    """The writer for an output path: by explicit name, else by extension."""
    if format_name:
        f = by_name(format_name)
        if f.write is None:
            raise BTFError(path, f"format {f.name} has no writer")
        return f
    ext = os.path.splitext(os.fspath(path))[1].lower()
    for f in _FORMATS:
        if f.write is not None and ext in f.extensions:
            return f
    if ext == "":
        for f in _FORMATS:
            if f.write is not None and f.is_dir:
                return f
    known = sorted({e for f in _FORMATS if f.write for e in f.extensions})
    raise BTFError(path, f"no writer for extension {ext!r}; use one of {', '.join(known)} "
                         f"(or a folder name without extension)")
