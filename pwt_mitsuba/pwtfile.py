"""The ``.pwt`` file: compressed BTFs (Polynomial Wavelet Trees, PTM, per-view PCA).

This module is the container of ``.pwt`` files: it reads and writes them, and the
Mitsuba plugin loads them through it without the encoder.  What a header holds
beyond the fields every kind has, and what a view block holds, is the kind's
(:mod:`pwt_mitsuba.kinds`: one class per kind, with its header and block writers).
The byte layout is documented in ``docs/format.md``; in short (little-endian)::

    8 bytes   magic b"PWTFILE\\x00"
    u32       format version (VERSION)
    u32       header length N
    N bytes   header, zlib-compressed UTF-8 JSON: kind, sizes, direction tables,
              then the kind's fields
    u32       CRC-32 of the header bytes
    V x       view table entry: u64 offset, u64 stored length, u32 CRC-32
    u32       CRC-32 of the view table
    ...       one block per view (its layout is the kind's)

Kinds: ``pwt`` (wavelet packet trees of light-basis coefficient images, LZMA2),
``ptm-rgb`` / ``ptm-lrgb`` (Malzbender PTM, 18 / 9 B per texel) and ``pca``
(per-view PCA).

:func:`open_pwt` returns a :class:`PWTBTF` (a :class:`~pwt_mitsuba.btf.BTF`)
whose ``view(i)`` decodes view ``i`` at the measured lights, whose
:meth:`PWTBTF.eval_view` evaluates it at any light directions, and whose
``kind`` is its :class:`~pwt_mitsuba.kinds.Kind` (``kind.name``, the kind's header
fields and decoders).

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba.kinds import ptm_block, ptm_header
>>> d = Directions.from_rings(((0.0, 1, 0.0), (40.0, 5, 0.0)))
>>> hdr = ptm_header(name="grey", width=2, height=2, view_dirs=d, light_dirs=d, kind="ptm-rgb")
>>> blk = ptm_block([0.0] * 5 + [1.0 / 255], [0] * 6, bytes([0, 0, 0, 0, 0, 128] * 12))
>>> p = os.path.join(tempfile.mkdtemp(), "g.pwt")
>>> _ = write_pwt(p, hdr, [blk] * len(d))
>>> b = open_pwt(p)
>>> round(float(b.view(3).array[0]), 4), b.kind.name
(0.502, 'ptm-rgb')
"""

from __future__ import annotations

import json
import os
import struct
import zlib

from . import limits as L
from .atomic import protect_input
from .btf import BTF
from .container import ContainerReader, write_container
from .directions import Directions
from .errors import BTFError
from .kinds import KINDS, kind_class
from .principal import read_render_field

__all__ = ["MAGIC", "VERSION", "PWTBTF", "open_pwt", "write_pwt", "header_bytes",
           "table_bytes", "sniff"]

MAGIC = b"PWTFILE\x00"
#: newest format version; version 1 ``pwt`` blocks have no tabulated light bases
VERSION = 2


# -- writing ------------------------------------------------------------------------
def header_bytes(header: dict) -> bytes:
    """The stored form of a header: zlib-compressed UTF-8 JSON."""
    return zlib.compress(json.dumps(header, sort_keys=True).encode("utf-8"), 9)


def table_bytes(table) -> int:
    """Bytes a light-sampling table (:class:`~pwt_mitsuba.sampling.SamplingTable`) adds to
    a header (its JSON, zlib-compressed as the header is; 0 for None) -- an estimate
    within a few bytes of the header's growth."""
    if table is None:
        return 0
    return len(header_bytes({"sampling": table.to_json()}))


def write_pwt(path, header: dict, blocks, *, inputs=()) -> int:
    """Write a ``.pwt`` file from a header and an iterable of per-view blocks (the
    kind's writers make both: :mod:`pwt_mitsuba.kinds`).

    Blocks are consumed one at a time (streaming).  Returns the file size in
    bytes.  The file appears only when complete.
    """
    if header.get("kind") not in KINDS:
        raise BTFError(path, f"unknown .pwt kind {header.get('kind')!r}")
    hbytes = header_bytes(header)
    return write_container(path, MAGIC, VERSION, hbytes, blocks,
                           len(header["view_dirs"]["theta"]), inputs=inputs)


# -- reading ------------------------------------------------------------------------
class PWTBTF(BTF):
    """A compressed BTF read from a ``.pwt`` file (any kind).

    Beyond :class:`~pwt_mitsuba.btf.BTF`: ``header`` (the parsed JSON), ``version``
    (the file's format version), ``bytes_on_disk`` and ``kind``, the file's
    :class:`~pwt_mitsuba.kinds.Kind`, which holds the kind's header fields and
    decodes its blocks.
    """

    format = "pwt"

    def __init__(self, path):
        self._c = ContainerReader(path, MAGIC, VERSION, ".pwt file")
        self.bytes_on_disk = self._c.size
        self.version = self._c.version
        try:
            self._parse(self._c.path, self._c.header_bytes)
        except BaseException:
            self._c.close()
            raise

    def _parse(self, path, hbytes):
        # the header's size is not stored: bound it by MAX_HEADER_BYTES (a zlib bomb
        # stops there), its nesting by MAX_JSON_DEPTH, then type-check every field used
        h = L.load_json(path, "header", L.zlib_bounded(path, "header", hbytes))
        if not isinstance(h, dict):
            raise BTFError(path, f"header must be a JSON object, not {type(h).__name__}")
        kind = h.get("kind")
        kind_cls = kind_class(path, kind)
        for key in ("width", "height", "view_dirs", "light_dirs"):
            if key not in h:
                raise BTFError(path, f"header has no field {key}")
        width = L.check_int(path, "width", h["width"], 1, 1 << 31)
        height = L.check_int(path, "height", h["height"], 1, 1 << 31)
        name, meta = h.get("name", "pwt"), h.get("meta", {})
        cos_inc = h.get("cosine_included", True)
        if not isinstance(name, str) or not isinstance(meta, dict) or \
                not isinstance(cos_inc, bool):
            raise BTFError(path, "header is malformed: field name must be a string, meta an "
                                 "object, cosine_included true or false")
        views, lights = L.json_direction_tables(path, h)
        super().__init__(path=path, name=name, width=width, height=height,
                         view_dirs=views, light_dirs=lights, cosine_included=cos_inc,
                         meta=dict(meta))
        self.header = h
        L.check_view(path, self.n_lights, width, height)
        self.kind = kind_cls(path=path, version=self.version, light_dirs=lights, width=width,
                             height=height, blocks=self._c.block)
        try:
            self.kind.parse(h)
        except BTFError as e:
            raise BTFError(path, e.problem) from None
        except (ValueError, KeyError, TypeError, IndexError, OverflowError) as e:
            raise BTFError(path, f"{kind} header is malformed ({e!r})") from None
        #: the render store the encoder chose (:mod:`pwt_mitsuba.principal`): the rank of
        #: the principal planes, the header's ``render`` field (None in older files) and
        #: its principal subspace, the columns ``[n_views, n_planes, rank]`` (None: the
        #: plugin solves at load)
        self.render_rank, self.render, self.render_rotation = read_render_field(
            path, h, self.n_views, self.kind.plane_layout()["n_planes"])
        self._c.read_table(self.n_views)

    def sampling_table(self):
        """The header's light-sampling table (:class:`~pwt_mitsuba.sampling.SamplingTable`,
        computed by the encoder from the raw data), or None in files written without
        one; a malformed table is a :class:`BTFError`."""
        obj = self.header.get("sampling")
        if obj is None:
            return None
        from .sampling import SamplingTable
        return SamplingTable.from_json(self.path, obj, self.n_views, self.n_lights)

    def _read_view(self, i):
        return self.eval_view(i, self.light_dirs)

    def eval_view(self, i: int, lights: Directions):
        """View ``i`` evaluated at any light directions: tensor [len(lights), H, W, 3].

        PWT and PTM evaluate their polynomials; tabulated light functions (per-view
        PCA weights, and PWT's principal light functions) are interpolated
        barycentrically over the Delaunay triangulation of the measured lights in
        paraboloid space, clamped onto its hull (as the ``pwt`` plugin does).
        """
        i = self._view_index(i)
        blob = self.kind.payload(i)
        try:
            return self.kind.eval_view(i, blob, lights)
        except BTFError:
            raise
        except (struct.error, ValueError, IndexError) as e:
            raise BTFError(self.path, f"view {i} block is malformed ({e})") from None

    def summary(self) -> dict:
        s = super().summary()
        s.update({"kind": self.kind.name, "bytes": self.bytes_on_disk})
        s.update(self.kind.summary_fields())
        return s

    def close(self):
        self._c.close()


def open_pwt(path) -> PWTBTF:
    """Open a ``.pwt`` file (any kind) as a BTF, registered as an input of this process
    (:func:`pwt_mitsuba.atomic.protect_input`): no later output may overwrite it."""
    btf = PWTBTF(path)
    protect_input(path)
    return btf


def sniff(path, head) -> bool:
    """A ``.pwt`` file: ``head`` (its first bytes) starts with :data:`MAGIC`."""
    return head is not None and head.startswith(MAGIC)
