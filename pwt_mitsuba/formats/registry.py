"""The table of BTF file formats, and content-based format detection.

:data:`FORMATS` lists every format as a :class:`Format`: a name, file extensions, a
``sniff`` test on the file's first bytes (or on a folder), an ``open`` function
returning a :class:`~pwt_mitsuba.btf.BTF`, and optionally a ``write`` function.  The
format modules only provide those functions; this table is the one place that
names them.  :func:`detect` picks a reader by content.

Sniffing order (the order of :data:`FORMATS`, which is also the order
:func:`formats` and ``pwt-info`` list them in and the order of ``known: ...`` in
messages): a file is given to the first file format whose ``sniff`` accepts its
first :data:`HEAD_BYTES` bytes, a folder to the first folder format that accepts it.
The formats with a signature (``.rbtf``, ``.pwt``, UBO2014) come first; their
signatures exclude each other, so their order among themselves does not matter.
``ubo2003-zip`` accepts any zip archive, so it comes after every format with a
signature: a zip that none of them claims gets its reader's message.  A new format
with a signature goes before ``ubo2003-zip``; one that recognises zips by their
members goes before it too, with a ``sniff`` that looks at the members.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, Optional

from .. import pwtfile
from ..errors import BTFError
from ..limits import check_regular_file
from . import rawbtf, ubo2003, ubo2014

__all__ = ["Format", "FORMATS", "formats", "detect", "by_name", "for_output", "HEAD_BYTES"]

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


#: every format, in sniffing order (module doc)
FORMATS = (
    Format(
        name="rawbtf",
        extensions=(".rbtf",),
        sniff=rawbtf.sniff,
        open=rawbtf.open_rawbtf,
        write=rawbtf.write_rawbtf,
        description="pwt-mitsuba raw-BTF container (lossless float16/float32, per-view zlib)",
        write_options=("dtype",),
    ),
    Format(
        name="pwt",
        extensions=(".pwt",),
        sniff=pwtfile.sniff,
        open=pwtfile.open_pwt,
        write=None,
        description="compressed BTF: Polynomial Wavelet Tree, PTM or per-view PCA (pwt-encode)",
    ),
    Format(
        name="ubo2014",
        extensions=(".btf",),
        sniff=ubo2014.sniff,
        open=ubo2014.open_ubo2014,
        write=ubo2014.write_dfmf,
        description="UBO2014 .btf: DFMF / FMF matrix factorisation (Bonn BTF database); "
                    "writes DFMF by truncated SVD",
        write_options=("components", "color_model", "dtype", "power_iterations", "oversample",
                       "seed"),
    ),
    Format(
        name="ubo2003-zip",
        extensions=(".zip",),
        sniff=ubo2003.sniff_zip,
        open=ubo2003.open_ubo2003_zip,
        write=ubo2003.write_ubo2003_zip,
        description="UBO2003 / ATRIUM zip of images named '... tlTTT plPPP tvTTT pvPPP.ext' "
                    "(JPEG/PNG gamma 2.2, EXR/HDR linear)",
        write_options=("image_format", "quality", "dtype"),
    ),
    Format(
        name="image-folder",
        extensions=(),
        sniff=ubo2003.sniff_folder,
        open=ubo2003.open_image_folder,
        write=ubo2003.write_image_folder,
        is_dir=True,
        description="folder of UBO-named EXR/PNG/JPEG/HDR images (recursive)",
        write_options=("image_format", "quality", "dtype"),
    ),
)


def formats() -> list:
    """All formats, in sniffing order."""
    return list(FORMATS)


def by_name(name: str) -> Format:
    for f in FORMATS:
        if f.name == name:
            return f
    raise BTFError(None, f"unknown format {name!r}; known: {', '.join(f.name for f in FORMATS)}")


def detect(path) -> Format:
    """Identify the format of an existing file or folder by its content."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise BTFError(path, "no such file or folder")
    if os.path.isdir(path):
        for f in FORMATS:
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
    for f in FORMATS:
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
    for f in FORMATS:
        if f.write is not None and ext in f.extensions:
            return f
    if ext == "":
        for f in FORMATS:
            if f.write is not None and f.is_dir:
                return f
    known = sorted({e for f in FORMATS if f.write for e in f.extensions})
    raise BTFError(path, f"no writer for extension {ext!r}; use one of {', '.join(known)} "
                         f"(or a folder name without extension)")
