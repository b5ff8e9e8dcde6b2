"""Readers and writers of every BTF file format, behind two functions.

* :func:`open_btf` -- open any supported BTF (format chosen by content);
* :func:`write_btf` -- write a BTF in the format its output path names.

Supported formats are the table :data:`pwt_mitsuba.formats.registry.FORMATS` (in
sniffing order; also listed by ``pwt-info``); their layouts are documented in
``docs/formats-ubo2003.md`` (UBO2003/ATRIUM zip and image folders),
``docs/formats-ubo2014.md`` (DFMF/FMF) and ``docs/rawbtf.md`` (``.rbtf``).

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((5, 4, 4, 3), 0.5), d, d, 4, 4, name="grey")
>>> p = os.path.join(tempfile.mkdtemp(), "grey.rbtf")
>>> write_btf(b, p)
>>> open_btf(p).format
'rawbtf'
"""

from __future__ import annotations

import os

from ..atomic import protect_input
from ..btf import BTF
from ..errors import BTFError
from . import registry

__all__ = ["open_btf", "write_btf", "registry"]


def open_btf(path) -> BTF:
    """Open the BTF at ``path`` (file or folder), whatever its format.

    Raises :class:`~pwt_mitsuba.errors.BTFError` for unreadable, corrupt or
    inconsistent input.  An opened file or folder is registered as an input
    of this process (:func:`pwt_mitsuba.atomic.protect_input`): no later
    output of the process may overwrite, contain or lie inside it.
    """
    fmt = registry.detect(path)
    btf = fmt.open(os.fspath(path))
    protect_input(path)
    return btf


def write_btf(btf: BTF, path, *, format: str | None = None, progress=None, **options) -> None:
    """Write ``btf`` to ``path`` in the format named by ``format`` or the extension.

    Options are format specific (``dtype`` for ``.rbtf``, ``components`` for
    UBO2014 DFMF, ``quality``/``image_format`` for UBO2003 zips ...).  The
    output appears only when complete; an existing input is never overwritten.
    """
    fmt = registry.for_output(path, format)
    unknown = set(options) - set(fmt.write_options)
    if unknown:
        raise BTFError(path, f"format {fmt.name} does not take option(s) "
                             f"{', '.join(sorted(unknown))}")
    fmt.write(btf, os.fspath(path), progress=progress, **options)
