"""pwt_mitsuba/container.py: the checked container .rbtf and .pwt share -- round trip,
its sizes, and a one-line BTFError naming the file for every corruption and truncation."""

from __future__ import annotations

import os
import struct

import pytest

from pwt_mitsuba.container import (
    CRC_BYTES,
    ENTRY,
    PREFIX_BYTES,
    VIEW_ENTRY_BYTES,
    ContainerReader,
    file_bytes,
    fixed_bytes,
    table_offset,
    view_bytes,
    write_container,
)
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.limits import MAX_HEADER_BYTES

SIG = b"TESTSIG\x00"
HEADER = b'{"views": 3}'
BLOCKS = [b"first", b"", b"the third block"]


@pytest.fixture
def container(tmp_path):
    p = str(tmp_path / "c.bin")
    write_container(p, SIG, 3, HEADER, iter(BLOCKS), len(BLOCKS))
    return p


def _open(p, n_views=len(BLOCKS), version=3):
    r = ContainerReader(p, SIG, version, "test file")
    r.read_table(n_views)
    return r, [r.block(i) for i in range(n_views)]


def _one_line_naming(e, path):
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    return msg


def test_round_trip(container):
    r, blocks = _open(container)
    assert (r.version, r.header_bytes, blocks) == (3, HEADER, BLOCKS)
    assert r.size == os.path.getsize(container) == file_bytes(len(HEADER), map(len, BLOCKS))
    with open(container, "rb") as f:
        data = f.read()
    assert data[:8] == SIG and struct.unpack_from("<II", data, 8) == (3, len(HEADER))
    # the blocks lie after the table, in order, where the table says
    off = table_offset(len(HEADER)) + len(BLOCKS) * VIEW_ENTRY_BYTES + CRC_BYTES
    for (o, n, _), b in zip(r.table, BLOCKS):
        assert (o, data[o:o + n]) == (off, b)
        off += n
    r.close()
    r.close()                                        # idempotent


def test_sizes():
    assert (PREFIX_BYTES, CRC_BYTES, VIEW_ENTRY_BYTES, ENTRY.size) == (16, 4, 20, 20)
    assert table_offset(10) == 16 + 10 + 4
    assert fixed_bytes(10) == 16 + 10 + 4 + 4
    assert view_bytes(7) == 27
    assert file_bytes(10, [1, 2]) == fixed_bytes(10) + view_bytes(1) + view_bytes(2)


def test_container_sizes_of_every_kind(tmp_path):
    """Moved from test_kinds: the sizes of real .pwt files of every kind."""
    from test_kinds import DIRS, NL, H, W, _files
    from pwt_mitsuba.pwtfile import open_pwt
    files = _files(str(tmp_path))
    for p in files.values():
        f = open_pwt(p)
        hlen = len(f._c.header_bytes)
        blocks = [f._c.table[i][1] for i in range(f.n_views)]
        assert os.path.getsize(p) == file_bytes(hlen, blocks) == f.bytes_on_disk
        assert fixed_bytes(hlen) == 8 + 4 + 4 + hlen + 4 + 4
        assert view_bytes(7) == 7 + ENTRY.size == 27
    from encoder.pca import pca_bytes
    from pwt_mitsuba.btf import FunctionBTF
    b = FunctionBTF(lambda i: None, DIRS, DIRS, W, H)
    hw3 = W * H * 3
    assert pca_bytes(b, 2) == NL * (20 + 4 + 8 * 3 + 4 * NL * 2 + 3 * hw3)


@pytest.mark.parametrize("where,match", [
    ("header", "header checksum mismatch (file is corrupt)"),
    ("table", "view table checksum mismatch (file is corrupt)"),
    ("block", "view 2 checksum mismatch (file is corrupt)"),
    ("header crc", "header checksum mismatch (file is corrupt)"),
    ("table crc", "view table checksum mismatch (file is corrupt)"),
])
def test_a_flipped_byte_is_refused(tmp_path, container, where, match):
    data = bytearray(open(container, "rb").read())
    t0 = table_offset(len(HEADER))
    pos = {"header": PREFIX_BYTES + 3, "header crc": PREFIX_BYTES + len(HEADER),
           "table": t0 + VIEW_ENTRY_BYTES + 2,
           "table crc": t0 + len(BLOCKS) * VIEW_ENTRY_BYTES,
           "block": len(data) - 4}[where]
    data[pos] ^= 0x01
    p = str(tmp_path / "bad.bin")
    open(p, "wb").write(bytes(data))
    with pytest.raises(BTFError) as e:
        _open(p)
    assert _one_line_naming(e, p) == f"{p}: {match}"


def test_every_truncation_is_refused(tmp_path, container):
    data = open(container, "rb").read()
    p = str(tmp_path / "cut.bin")
    for n in range(len(data)):
        open(p, "wb").write(data[:n])
        with pytest.raises(BTFError) as e:
            _open(p)
        assert "truncated" in _one_line_naming(e, p), (n, str(e.value))


def test_signature_version_and_header_length(tmp_path, container):
    data = bytearray(open(container, "rb").read())
    p = str(tmp_path / "v.bin")

    def refused(blob, match, version=3):
        open(p, "wb").write(bytes(blob))
        with pytest.raises(BTFError, match=match) as e:
            ContainerReader(p, SIG, version, "test file")
        _one_line_naming(e, p)

    refused(b"OTHERSIG" + data[8:], r"not a test file \(signature b'OTHERSIG'\)")
    refused(data, "test file format version 3 is newer than this reader .version 2.", 2)
    bad = bytearray(data)
    struct.pack_into("<I", bad, 8, 0)
    refused(bad, "invalid test file format version 0")
    bad = bytearray(data)
    struct.pack_into("<I", bad, 12, MAX_HEADER_BYTES + 1)
    refused(bad, f"header length field {MAX_HEADER_BYTES + 1} is more than")
    ContainerReader(container, SIG, 4, "test file").close()   # an older version reads


def test_a_view_outside_the_file_is_refused(tmp_path, container):
    """A view table entry (with a valid CRC) pointing past the end of the file."""
    import zlib
    data = bytearray(open(container, "rb").read())
    t0 = table_offset(len(HEADER))
    table = bytearray(data[t0:t0 + len(BLOCKS) * VIEW_ENTRY_BYTES])
    off, n, crc = ENTRY.unpack_from(table, VIEW_ENTRY_BYTES)
    ENTRY.pack_into(table, VIEW_ENTRY_BYTES, off, len(data), crc)
    data[t0:t0 + len(table)] = table
    struct.pack_into("<I", data, t0 + len(table), zlib.crc32(bytes(table)))
    p = str(tmp_path / "out.bin")
    open(p, "wb").write(bytes(data))
    with pytest.raises(BTFError) as e:
        _open(p)
    assert _one_line_naming(e, p) == f"{p}: view 1 lies outside the file (file is truncated)"


def test_writer_checks_the_view_count_and_leaves_nothing(tmp_path):
    p = str(tmp_path / "w.bin")
    with pytest.raises(BTFError, match="2 view blocks for 3 views") as e:
        write_container(p, SIG, 1, HEADER, BLOCKS[:2], 3)
    _one_line_naming(e, p)

    def failing():
        yield b"one"
        raise RuntimeError("the producer failed")
    with pytest.raises(RuntimeError):
        write_container(p, SIG, 1, HEADER, failing(), 2)
    assert os.listdir(tmp_path) == []


def test_not_a_regular_file(tmp_path):
    with pytest.raises(BTFError) as e:
        ContainerReader(str(tmp_path), SIG, 1, "test file")
    _one_line_naming(e, str(tmp_path))
