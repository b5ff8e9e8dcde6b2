"""The header of UBO2014 ``.btf`` files: layout constants and bounded reads.

The constants the reader (:mod:`pwt_mitsuba.formats.ubo2014`) and the writer
(:mod:`pwt_mitsuba.formats.dfmf_writer`) share, a :class:`Cursor` whose reads never
pass the file's end, and the reads of the header's parts before the factorisations:
the signature, the meta block, the direction tables, the image size and the rotations
(``docs/formats-ubo2014.md``).  Every count and size is checked against the file
length before anything is allocated.
"""

from __future__ import annotations

import os
import struct

from .. import limits as L
from ..directions import Directions
from ..errors import BTFError

__all__ = ["SIGNATURE_DFMF", "COLOR_MODELS", "UNSUPPORTED_MODELS", "YUV_TO_RGB", "LOG_EPS",
           "SCALARS", "DTYPE_SIZES", "HALF_MAX", "META_MIN", "Cursor", "cstr", "signature",
           "meta_block", "directions", "image_size", "rotations"]

SIGNATURE_DFMF = b"!DFMF08FCR"
#: Colour models the reader decodes (btflib numbering).
COLOR_MODELS = {0: "RGB", 1: "YUV", 11: "log-YUV"}
#: Colour models known from btflib but not decoded (named in the error).
UNSUPPORTED_MODELS = {3: "PCA colour matrix", 4: "YCoCg", 9: "a log variant",
                      10: "a log variant", 12: "a log variant"}
#: [R, G, B] = YUV_TO_RGB . [Y, U, V]  (btflib's YUV).
YUV_TO_RGB = ((1.0, 0.0, 1.13983), (1.0, -0.39465, -0.5806), (1.0, 2.03211, 0.0))
#: epsilon of the logarithmic models and of FMF's dynamic range reduction.
LOG_EPS = 1e-5
#: numpy dtype of the stored scalars, by their size in bytes
SCALARS = {2: "<f2", 4: "<f4", 8: "<f8"}
#: bytes of the scalar types the writer stores
DTYPE_SIZES = {"float16": 2, "float32": 4, "float64": 8}
HALF_MAX = 65504.0
#: the smallest meta block: size, version, 3 strings, ppmm, rgb scale
META_MIN = 4 + 4 + 3 * 80 + 4 + 12


# -- bounded reading ----------------------------------------------------------------
class Cursor:
    """Sequential little-endian reads that never go past the file length."""

    def __init__(self, fh, path, size):
        self.fh, self.path, self.size = fh, path, size

    @property
    def pos(self) -> int:
        return self.fh.tell()

    @property
    def left(self) -> int:
        return self.size - self.fh.tell()

    def need(self, n: int, what: str):
        if n > self.left:
            raise BTFError(self.path, f"file is truncated or corrupt: {what} needs {n} bytes "
                                      f"at offset {self.pos}, only {max(self.left, 0)} remain")

    def read(self, n: int, what: str) -> bytes:
        self.need(n, what)
        b = self.fh.read(n)
        if len(b) != n:
            raise BTFError(self.path, f"file is truncated (in {what})")
        return b

    def unpack(self, fmt: str, what: str):
        s = struct.Struct("<" + fmt)
        return s.unpack(self.read(s.size, what))

    def u8(self, what):
        return self.unpack("B", what)[0]

    def u32(self, what):
        return self.unpack("I", what)[0]

    def i32(self, what):
        return self.unpack("i", what)[0]

    def skip(self, n: int, what: str):
        self.need(n, what)
        self.fh.seek(n, os.SEEK_CUR)


def cstr(raw: bytes) -> str:
    """A fixed-size string field: up to its first NUL, latin-1, stripped."""
    return raw.split(b"\0", 1)[0].decode("latin-1").strip()


# -- the header's parts --------------------------------------------------------------
def signature(cur):
    """``(variant, has_rotations, meta)`` from the signature; the cursor ends after it."""
    path = cur.path
    head = cur.fh.read(10)
    if head.startswith(b"!DFMF08FC"):
        variant, base = "DFMF", 9
    elif head.startswith(b"!FMF12FCE"):
        variant, base = "FMF", 9
    elif head[:1] == b"!" and head[1:4] in (b"FMF", b"PVF", b"BDI"):
        raise BTFError(path, f"UBO BTF variant {head[:10]!r} is not supported "
                             f"(only DFMF !DFMF08FCR and FMF !FMF12FCE[R])")
    else:
        raise BTFError(path, f"not a UBO2014 BTF: bad signature {head[:10]!r} "
                             f"(expected !DFMF08FCR or !FMF12FCER)")
    has_rot = head[base:base + 1] == b"R"
    if has_rot:  # an "R" could also be the low byte of a signature-without-R meta size
        with_r = struct.unpack("<I", (cur.fh.read(4) + b"\0\0\0\0")[:4])[0]
        has_rot = META_MIN <= with_r <= cur.size
    cur.fh.seek(base + (1 if has_rot else 0))
    meta = {"signature": (head[:base + 1] if has_rot else head[:base]).decode("ascii")}
    return variant, has_rot, meta


def meta_block(cur, meta) -> bool:
    """Read the meta block into ``meta``; returns the cosine flag (3 channels only)."""
    path = cur.path
    m0 = cur.pos
    msize = cur.u32("meta block size")
    if msize < META_MIN or m0 + msize > cur.size:
        raise BTFError(path, f"meta block size {msize} is invalid for a file of "
                             f"{cur.size} bytes")
    mend = m0 + msize
    version = cur.u32("meta version")
    meta["meta_version"] = version
    meta["measurement_setup"] = cstr(cur.read(80, "meta strings"))
    meta["image_sensor"] = cstr(cur.read(80, "meta strings"))
    meta["light_source"] = cstr(cur.read(80, "meta strings"))
    (meta["ppmm"],) = cur.unpack("f", "ppmm")
    meta["rgb_scale"] = list(cur.unpack("3f", "RGB scale"))
    cosine = False
    n_channels = 3
    names = ["R", "G", "B"]

    def inside(n, what):
        if cur.pos + n > mend:
            raise BTFError(path, f"meta block (size {msize}) is too short for {what}")

    if version > 1:
        inside(4, "the cosine flag")
        cosine = bool(cur.u32("cosine flag"))
    if version > 2:
        inside(4, "the XML length")
        n = cur.u32("XML length")
        inside(n, f"its XML ({n} bytes)")
        xml = cur.read(n, "XML")
        meta["xml"] = xml.split(b"\0", 1)[0].decode("utf-8", "replace")
    if version > 3:
        inside(4, "the channel count")
        n_channels = cur.u32("channel count")
        inside(4 * n_channels, f"{n_channels} channel names")
        names = []
        for c in range(n_channels):
            inside(4, "a channel name length")
            n = cur.u32("channel name length")
            inside(n, f"channel name {c} ({n} bytes)")
            names.append(cstr(cur.read(n, "channel name")))
    cur.fh.seek(mend)
    meta["channel_names"] = names
    if n_channels != 3:
        raise BTFError(path, f"{n_channels} colour channels; only 3-channel (colour) "
                             f"BTFs are supported")
    return cosine


def directions(cur):
    """``(view_dirs, light_dirs)`` from the per-view tables (radians in the file); every
    view must list the same lights."""
    path = cur.path
    n_views = cur.u32("view count")
    if n_views == 0:
        raise BTFError(path, "the view count is 0")
    L.check_directions(path, "view count", n_views)
    cur.need(12 * n_views, f"{n_views} view directions")
    vth, vph, lights0 = [], [], None
    for v in range(n_views):
        t, p, nl = cur.unpack("ffI", f"view direction {v}")
        if nl == 0:
            raise BTFError(path, f"view {v} has no light directions")
        L.check_directions(path, f"light count of view {v}", nl)
        if lights0 is not None and nl != len(lights0) // 2:
            raise BTFError(path, f"view {v} lists {nl} light directions but view 0 "
                                 f"lists {len(lights0) // 2}; the light counts must agree")
        cur.need(8 * nl + 12 * (n_views - v - 1),
                 f"{nl} light directions of view {v} and the remaining views")
        ls = struct.unpack(f"<{2 * nl}f", cur.read(8 * nl, f"lights of view {v}"))
        if lights0 is None:
            lights0 = ls
        elif ls != lights0:
            bad = [k for k in range(len(ls)) if not abs(ls[k] - lights0[k]) <= 1e-5]
            if bad:
                j = bad[0] // 2
                a = (ls[2 * j], ls[2 * j + 1])
                b = (lights0[2 * j], lights0[2 * j + 1])
                raise BTFError(path, f"light {j} of view {v} is (theta, phi) = "
                                     f"({a[0]:.6g}, {a[1]:.6g}) rad but "
                                     f"({b[0]:.6g}, {b[1]:.6g}) in view 0; per-view light "
                                     f"tables are not supported")
        vth.append(t)
        vph.append(p)
    try:
        return (Directions.from_radians(vth, vph),
                Directions.from_radians(lights0[0::2], lights0[1::2]))
    except BTFError as e:
        raise BTFError(path, f"direction table: {e.problem}") from None


def image_size(cur, n_lights):
    """``(width, height)``, checked so that one decoded view can be allocated."""
    path = cur.path
    width, height = cur.unpack("II", "image size")
    if width == 0 or height == 0:
        raise BTFError(path, f"image size {width} x {height} is empty")
    # one decoded view, float32 [nL, H, W, 3] (and each channel's [nL, W * H]
    # product): checked here, before anything is read or allocated
    L.check_view(path, n_lights, width, height)
    return width, height


def rotations(cur, meta):
    n_rot = cur.u32("rotation count")
    cur.need(36 * n_rot, f"{n_rot} rotation matrices")
    rot = cur.read(36 * n_rot, "rotations")
    meta["n_rotations"] = n_rot
    if n_rot <= 4096:
        meta["rotations"] = [list(struct.unpack_from("<9f", rot, 36 * i))
                             for i in range(n_rot)]
