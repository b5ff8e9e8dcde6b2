"""The project's raw-BTF container (``.rbtf``): lossless, per-view, checked.

Layout (little-endian; full description in ``docs/rawbtf.md``)::

    8 bytes   magic  b"PWTRBTF\\x00"
    u32       format version (currently 1)
    u32       header length N
    N bytes   header, UTF-8 JSON (sizes, dtype, direction tables, metadata)
    u32       CRC-32 of the header bytes
    V x       view table entry: u64 offset, u64 stored length, u32 CRC-32
    u32       CRC-32 of the view table
    ...       view blocks: zlib stream of the byte-shuffled float16/float32
              array [n_lights, height, width, 3], one block per view

Values are stored exactly as float16 (default; values must fit half range) or
float32.  Each view decodes on its own, so readers stream view by view.

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 3, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((4, 2, 2, 3), 0.25 * (i + 1)), d, d, 2, 2)
>>> p = os.path.join(tempfile.mkdtemp(), "x.rbtf")
>>> write_rawbtf(b, p)
>>> r = open_rawbtf(p)
>>> float(r.view(2).array[0])
0.75
"""

from __future__ import annotations

import json
import os
import zlib

from .. import compute as C
from .. import limits as L
from ..btf import BTF
from ..container import ContainerReader, write_container
from ..errors import BTFError

__all__ = ["open_rawbtf", "write_rawbtf", "sniff", "RawBTF", "MAGIC", "VERSION"]

MAGIC = b"PWTRBTF\x00"
VERSION = 1
_DTYPES = {"float16": 2, "float32": 4}
HALF_MAX = 65504.0


def _shuffle(raw: bytes, itemsize: int) -> bytes:
    import numpy as np
    a = np.frombuffer(raw, dtype=np.uint8).reshape(-1, itemsize)
    return a.T.tobytes()


def _unshuffle(raw: bytes, itemsize: int) -> bytes:
    import numpy as np
    a = np.frombuffer(raw, dtype=np.uint8).reshape(itemsize, -1)
    return a.T.tobytes()


class RawBTF(BTF):
    """Reader of ``.rbtf`` files (validates everything before decoding)."""

    format = "rawbtf"

    def __init__(self, path):
        self._c = ContainerReader(path, MAGIC, VERSION, "raw-BTF container")
        try:
            self._parse_header(self._c.path, self._c.header_bytes)
        except BaseException:
            self._c.close()
            raise

    def _parse_header(self, path, hbytes):
        h = L.load_json(path, "header", hbytes)
        if not isinstance(h, dict):
            raise BTFError(path, f"header must be a JSON object, not {type(h).__name__}")
        for key in ("width", "height", "dtype", "view_dirs", "light_dirs"):
            if key not in h:
                raise BTFError(path, f"header is malformed: no field {key}")
        width = L.check_int(path, "width", h["width"], -(1 << 63), 1 << 31)
        height = L.check_int(path, "height", h["height"], -(1 << 63), 1 << 31)
        dtype = h["dtype"]
        if not isinstance(dtype, str) or dtype not in _DTYPES:
            raise BTFError(path, f"unsupported sample type {dtype!r}")
        if width <= 0 or height <= 0 or width * height > 1 << 31:
            raise BTFError(path, f"invalid image size {width} x {height}")
        name = h.get("name", os.path.splitext(os.path.basename(path))[0])
        meta = h.get("meta", {})
        cos_inc = h.get("cosine_included", True)
        shuffle = h.get("shuffle", True)
        if not isinstance(name, str) or not isinstance(meta, dict) or \
                not isinstance(cos_inc, bool) or not isinstance(shuffle, bool):
            raise BTFError(path, "header is malformed: name must be a string, meta an "
                                 "object, cosine_included and shuffle true or false")
        views, lights = L.json_direction_tables(path, h)
        L.check_view(path, len(lights), width, height)
        super().__init__(path=path, name=name, width=width, height=height,
                         view_dirs=views, light_dirs=lights, cosine_included=cos_inc,
                         meta=dict(meta))
        self.dtype = dtype
        self._shuffle = shuffle
        self._c.read_table(self.n_views)
        self.raw_view_bytes = self.n_lights * height * width * 3 * _DTYPES[dtype]

    def _read_view(self, i):
        import numpy as np
        blob = self._c.block(i)
        raw = L.zlib_bounded(self.path, f"view {i}", blob, self.raw_view_bytes)
        isz = _DTYPES[self.dtype]
        if self._shuffle:
            raw = _unshuffle(raw, isz)
        a = np.frombuffer(raw, dtype=np.float16 if isz == 2 else np.float32)
        return C.from_numpy(a.reshape(self.view_shape))

    def close(self):
        self._c.close()


def open_rawbtf(path) -> RawBTF:
    """Open a ``.rbtf`` container."""
    return RawBTF(path)


def write_rawbtf(btf: BTF, path, *, dtype: str = "float16", level: int = 6,
                 progress=None, inputs=()) -> None:
    """Write ``btf`` as a raw-BTF container, streaming one view at a time.

    Parameters
    ----------
    btf : BTF
        Source (any reader's BTF, or a :class:`~pwt_mitsuba.btf.FunctionBTF`).
    path : str
        Output file; written under a temporary name and renamed at the end.
    dtype : {"float16", "float32"}
        Stored sample type.  float16 refuses values beyond half range.
    level : int
        zlib level (0-9).
    progress : callable or None
        Called once per view written.
    """
    import numpy as np
    if dtype not in _DTYPES:
        raise BTFError(path, f"unsupported dtype {dtype!r}; use float16 or float32")
    header = {
        "name": btf.name, "width": btf.width, "height": btf.height, "channels": 3,
        "dtype": dtype, "codec": "zlib", "shuffle": True,
        "cosine_included": btf.cosine_included,
        "view_dirs": btf.view_dirs.to_json(), "light_dirs": btf.light_dirs.to_json(),
        "layout": "[light][row][column][rgb], row 0 = first stored row",
        "meta": btf.meta,
    }
    hbytes = json.dumps(header, sort_keys=True).encode("utf-8")
    nv = btf.n_views
    np_dtype = np.float16 if dtype == "float16" else np.float32
    src = [btf.path] + list(inputs)

    def blocks():
        for i in range(nv):
            a = C.to_numpy(btf.view(i))
            if dtype == "float16":
                m = float(np.max(np.abs(a))) if a.size else 0.0
                if m > HALF_MAX:
                    raise BTFError(path, f"view {i} has values up to {m:g}, beyond "
                                         f"float16 range; write with dtype='float32'")
            raw = _shuffle(a.astype(np_dtype).tobytes(), _DTYPES[dtype])
            yield zlib.compress(raw, level)
            if progress is not None:
                progress()

    write_container(path, MAGIC, VERSION, hbytes, blocks(), nv, inputs=src)


def sniff(path, head) -> bool:
    """A ``.rbtf`` container: ``head`` (its first bytes) starts with :data:`MAGIC`."""
    return head is not None and head.startswith(MAGIC)
