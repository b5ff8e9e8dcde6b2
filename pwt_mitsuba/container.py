"""The checked container that ``.rbtf`` and ``.pwt`` files share.

Layout (little-endian)::

    8 bytes   signature (per format)
    u32       format version
    u32       header length N
    N bytes   header (the format decides what it holds)
    u32       CRC-32 of the header bytes
    V x 20    view table: u64 offset, u64 stored length, u32 CRC-32 of the block
    u32       CRC-32 of the view table
    ...       one block per view

:class:`ContainerReader` validates everything against the file length before
anything is allocated and returns checked blocks; :func:`write_container`
streams blocks into a file that appears only when complete.  The sizes of
the layout's parts are named here once (:data:`PREFIX_BYTES`,
:data:`CRC_BYTES`, :data:`VIEW_ENTRY_BYTES`) and added up by
:func:`fixed_bytes`, :func:`view_bytes` and :func:`file_bytes`; nothing else
should re-derive them.

Example
-------
>>> import os, tempfile
>>> p = os.path.join(tempfile.mkdtemp(), "x.bin")
>>> size = write_container(p, b"EXAMPLE\\x00", 1, b"{}", [b"ab", b"cde"], 2)
>>> r = ContainerReader(p, b"EXAMPLE\\x00", 1, "example file")
>>> r.header_bytes, r.read_table(2), r.block(1)
(b'{}', 2, b'cde')
>>> size == os.path.getsize(p) == file_bytes(2, [2, 3]) == fixed_bytes(2) + view_bytes(2) + view_bytes(3)
True
"""

from __future__ import annotations

import os
import struct
import zlib

from .atomic import atomic_output
from .errors import BTFError
from .limits import (
    MAX_DIRECTIONS,
    MAX_HEADER_BYTES,
    check_directions,
    check_regular_file,
)

__all__ = ["ContainerReader", "write_container", "ENTRY", "PREFIX_BYTES", "CRC_BYTES",
           "VIEW_ENTRY_BYTES", "fixed_bytes", "view_bytes", "file_bytes", "table_offset"]

#: one view table entry: u64 offset, u64 stored length, u32 CRC-32 of the block
ENTRY = struct.Struct("<QQI")
#: bytes of a view table entry (20)
VIEW_ENTRY_BYTES = ENTRY.size
#: bytes before the header: 8-byte signature, u32 version, u32 header length (16)
PREFIX_BYTES = 16
#: bytes of a CRC-32 field (the header's, the view table's)
CRC_BYTES = 4


def table_offset(header_len: int) -> int:
    """File offset of the view table after a header of ``header_len`` bytes."""
    return PREFIX_BYTES + header_len + CRC_BYTES


def fixed_bytes(header_len: int) -> int:
    """Bytes of a container that do not grow with its views: signature, version,
    header length, the ``header_len`` header bytes and the two CRC fields."""
    return table_offset(header_len) + CRC_BYTES


def view_bytes(block_len: int) -> int:
    """Bytes one view adds to a container: its block and its view table entry."""
    return block_len + VIEW_ENTRY_BYTES


def file_bytes(header_len: int, block_lens) -> int:
    """Size of a container file with a ``header_len``-byte header and blocks of
    ``block_lens`` bytes (what :func:`write_container` writes)."""
    return fixed_bytes(header_len) + sum(view_bytes(n) for n in block_lens)


class ContainerReader:
    """Opens a container file and checks its signature, version and header.

    Parameters
    ----------
    path : str
    magic : bytes
        The format's 8-byte signature.
    version : int
        The newest format version this reader understands.
    label : str
        Name of the format in messages ("raw-BTF container", ".pwt file").
    """

    def __init__(self, path, magic: bytes, version: int, label: str):
        self.path = os.fspath(path)
        self.size = check_regular_file(self.path).st_size   # a FIFO would block open()
        try:
            self.fh = open(self.path, "rb")
        except OSError as e:
            raise BTFError(self.path, f"cannot open: {e.strerror or e}") from None
        try:
            self._parse(magic, version, label)
        except BaseException:
            self.fh.close()
            raise

    def _read(self, n, what):
        b = self.fh.read(n)
        if len(b) != n:
            raise BTFError(self.path, f"file is truncated (in the {what})")
        return b

    def _parse(self, magic, version, label):
        got = self._read(len(magic), "signature")
        if got != magic:
            raise BTFError(self.path, f"not a {label} (signature {got!r})")
        self.version, hlen = struct.unpack("<II", self._read(8, "version field"))
        if self.version > version:
            raise BTFError(self.path, f"{label} format version {self.version} is newer than "
                                      f"this reader (version {version}); upgrade pwt-mitsuba")
        if self.version < 1:
            raise BTFError(self.path, f"invalid {label} format version {self.version}")
        if hlen > MAX_HEADER_BYTES:
            raise BTFError(self.path, f"header length field {hlen} is more than the "
                                      f"{MAX_HEADER_BYTES} bytes a header may have")
        if table_offset(hlen) > self.size:
            raise BTFError(self.path, f"file is truncated (header length {hlen}, file size "
                                      f"{self.size})")
        self.header_bytes = self._read(hlen, "header")
        (hcrc,) = struct.unpack("<I", self._read(CRC_BYTES, "header checksum"))
        if zlib.crc32(self.header_bytes) != hcrc:
            raise BTFError(self.path, "header checksum mismatch (file is corrupt)")

    def read_table(self, n_views: int) -> int:
        """Read and check the view table of ``n_views`` entries; returns ``n_views``."""
        check_directions(self.path, "view table", n_views, MAX_DIRECTIONS)
        tsize = n_views * ENTRY.size
        if self.fh.tell() + tsize + CRC_BYTES > self.size:
            raise BTFError(self.path, "file is truncated (in the view table)")
        table = self._read(tsize, "view table")
        (tcrc,) = struct.unpack("<I", self._read(CRC_BYTES, "view table checksum"))
        if zlib.crc32(table) != tcrc:
            raise BTFError(self.path, "view table checksum mismatch (file is corrupt)")
        start = self.fh.tell()
        self.table = []
        for i in range(n_views):
            off, n, crc = ENTRY.unpack_from(table, i * ENTRY.size)
            if off < start or off + n > self.size:
                raise BTFError(self.path, f"view {i} lies outside the file (file is truncated)")
            self.table.append((off, n, crc))
        return n_views

    def block(self, i: int) -> bytes:
        """The stored bytes of view ``i``, checked against their CRC."""
        off, n, crc = self.table[i]
        try:
            self.fh.seek(off)
            blob = self.fh.read(n)
        except OSError as e:
            raise BTFError(self.path, f"view {i} cannot be read ({e.strerror or e})") from None
        if len(blob) != n:
            raise BTFError(self.path, f"view {i} is truncated")
        if zlib.crc32(blob) != crc:
            raise BTFError(self.path, f"view {i} checksum mismatch (file is corrupt)")
        return blob

    def close(self):
        if not self.fh.closed:
            self.fh.close()


def write_container(path, magic: bytes, version: int, header_bytes: bytes, blocks,
                    n_views: int, *, inputs=()) -> int:
    """Write a container from its header and an iterable of ``n_views`` blocks (streamed);
    returns its size in bytes.

    The file is written under a temporary name and renamed when complete;
    an exception raised while producing a block leaves nothing behind.
    """
    with atomic_output(path, inputs=inputs) as tmp:
        with open(tmp, "wb") as f:
            f.write(magic)
            f.write(struct.pack("<II", version, len(header_bytes)))
            f.write(header_bytes)
            f.write(struct.pack("<I", zlib.crc32(header_bytes)))
            table_pos = f.tell()
            f.write(b"\0" * (n_views * VIEW_ENTRY_BYTES + CRC_BYTES))
            entries = []
            for blk in blocks:
                entries.append((f.tell(), len(blk), zlib.crc32(blk)))
                f.write(blk)
            if len(entries) != n_views:
                raise BTFError(path, f"{len(entries)} view blocks for {n_views} views")
            table = b"".join(ENTRY.pack(*e) for e in entries)
            f.seek(table_pos)
            f.write(table)
            f.write(struct.pack("<I", zlib.crc32(table)))
            f.seek(0, os.SEEK_END)
            size = f.tell()
    return size
