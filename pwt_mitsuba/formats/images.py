"""Decode and encode single images held in memory: JPEG, PNG, OpenEXR, Radiance HDR.

This module is the image-bytes boundary of the UBO2003 / image-set formats.
Decoding and encoding use :class:`mitsuba.Bitmap` (libjpeg, libpng, OpenEXR
and Mitsuba's RGBE code): encoding into a :class:`mitsuba.MemoryStream`,
decoding from a file (Mitsuba's decoders overrun truncated memory streams, but
report truncated files cleanly); the pixel values then go to Dr.Jit tensors, where every conversion
(gamma, clamping, quantisation) is computed for whole image stacks at once.

Value conventions (the ones UBO2003 / ATRIUM data needs):

* integer images (8-bit JPEG, 8- or 16-bit PNG) are gamma encoded:
  ``linear = (value / max) ** 2.2`` -- a pure power 2.2, **not** the sRGB curve;
* OpenEXR (half or float) and Radiance RGBE ``.hdr`` are linear, kept as
  stored, HDR values never clamped;
* greyscale images are replicated to RGB, alpha channels are dropped.

Besides decoding, :func:`image_info` reads an image's size from its header
bytes alone, so readers can check a whole image set without decoding it.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> t = C.full((1, 2, 2, 3), 0.5)                    # one linear 2 x 2 image
>>> data = encode_images(t, "png")[0]
>>> image_info(data).width, image_info(data).kind
(2, 'png')
>>> lin = to_linear([decode_image(data)])
>>> abs(float(lin.array[0]) - 0.5) < 0.01
True
"""

from __future__ import annotations

import contextlib
import os
import struct
import tempfile
from typing import NamedTuple, Optional

import drjit as dr

from .. import compute as C
from ..errors import BTFError
from ..limits import MAX_IMAGE_PIXELS

__all__ = ["ImageInfo", "GAMMA", "KINDS", "kind_of", "image_info", "decode_image",
           "to_linear", "encode_images", "normalise_format", "HALF_MAX"]

#: exponent of the UBO2003 gamma curve (8-bit value v -> (v / 255) ** GAMMA)
GAMMA = 2.2
#: image kinds, with their file extension
KINDS = {"jpeg": ".jpg", "png": ".png", "exr": ".exr", "hdr": ".hdr"}
HALF_MAX = 65504.0

_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class ImageInfo(NamedTuple):
    """What an image header says: kind ('jpeg', 'png', 'exr', 'hdr'), width, height."""

    kind: str
    width: int
    height: int


def _fail(path, member, problem):
    where = f"member {member!r}: " if member is not None else ""
    return BTFError(path, where + problem)


def kind_of(head: bytes) -> Optional[str]:
    """Image kind from the first bytes (signature), or ``None``.

    Example
    -------
    >>> kind_of(b"\\x89PNG\\r\\n\\x1a\\n...."), kind_of(b"hello")
    ('png', None)
    """
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if head.startswith(b"\x76\x2f\x31\x01"):
        return "exr"
    if head.startswith(b"#?"):
        return "hdr"
    return None


class _NeedMore(Exception):
    """The header continues beyond the bytes given."""


def _jpeg_size(b: bytes):
    i = 2
    n = len(b)
    while True:
        while i < n and b[i] != 0xFF:          # tolerate padding between segments
            i += 1
        while i < n and b[i] == 0xFF:
            i += 1
        if i >= n:
            raise _NeedMore
        m = b[i]
        i += 1
        if m in (0xD8, 0x01) or 0xD0 <= m <= 0xD7:
            continue
        if m in (0xD9, 0xDA):
            raise ValueError("no frame header (SOF) before the image data")
        if i + 2 > n:
            raise _NeedMore
        seg = (b[i] << 8) | b[i + 1]
        if seg < 2:
            raise ValueError("bad segment length")
        if m in _SOF:
            if i + 7 > n:
                raise _NeedMore
            h, w = struct.unpack(">HH", b[i + 3:i + 7])
            return w, h
        i += seg


def _png_size(b: bytes):
    if len(b) < 24:
        raise _NeedMore
    if b[12:16] != b"IHDR":
        raise ValueError("first chunk is not IHDR")
    w, h = struct.unpack(">II", b[16:24])
    return w, h


def _exr_size(b: bytes):
    i = 8
    n = len(b)
    while True:
        j = b.find(b"\0", i)
        if j < 0:
            raise _NeedMore
        name = b[i:j]
        if not name:
            raise ValueError("no dataWindow attribute")
        k = b.find(b"\0", j + 1)
        if k < 0 or k + 5 > n:
            raise _NeedMore
        (size,) = struct.unpack("<i", b[k + 1:k + 5])
        if size < 0:
            raise ValueError("negative attribute size")
        start = k + 5
        if name == b"dataWindow":
            if start + 16 > n:
                raise _NeedMore
            x0, y0, x1, y1 = struct.unpack("<iiii", b[start:start + 16])
            return x1 - x0 + 1, y1 - y0 + 1
        i = start + size


def _hdr_size(b: bytes):
    end = b.find(b"\n\n")
    if end < 0:
        raise _NeedMore
    line_end = b.find(b"\n", end + 2)
    if line_end < 0:
        raise _NeedMore
    parts = b[end + 2:line_end].decode("ascii", "replace").split()
    if len(parts) != 4:
        raise ValueError("bad resolution line")
    dims = {parts[0][1:].upper(): int(parts[1]), parts[2][1:].upper(): int(parts[3])}
    return dims["X"], dims["Y"]


_SIZE = {"jpeg": _jpeg_size, "png": _png_size, "exr": _exr_size, "hdr": _hdr_size}


def image_info(head: bytes, *, path=None, member=None, complete: bool = True) -> ImageInfo:
    """Kind and size of an image from its first bytes, without decoding pixels.

    Parameters
    ----------
    head : bytes
        The image file's bytes (all of them, or a prefix).
    path, member : str, optional
        Named in the :class:`BTFError` raised for an unknown or broken header.
    complete : bool
        ``False`` when ``head`` is only a prefix: a header running past its end
        then returns ``None`` (read more and call again) instead of raising.

    Example
    -------
    >>> image_info(b"\\x89PNG\\r\\n\\x1a\\n\\0\\0\\0\\rIHDR\\0\\0\\0\\x04\\0\\0\\0\\x03\\x08\\x02")
    ImageInfo(kind='png', width=4, height=3)
    """
    kind = kind_of(head)
    if kind is None:
        if not complete and len(head) < 8:
            return None
        raise _fail(path, member, f"not a JPEG, PNG, OpenEXR or Radiance HDR image "
                                  f"(first bytes {bytes(head[:8])!r})")
    try:
        w, h = _SIZE[kind](head)
    except _NeedMore:
        if not complete:
            return None
        raise _fail(path, member, f"{kind.upper()} header is truncated") from None
    except (ValueError, KeyError, struct.error, UnicodeError) as e:
        raise _fail(path, member, f"{kind.upper()} header is corrupt ({e})") from None
    if w <= 0 or h <= 0:
        raise _fail(path, member, f"{kind.upper()} header gives an invalid size {w} x {h}")
    if w * h > MAX_IMAGE_PIXELS:
        raise _fail(path, member, f"{kind.upper()} header gives {w} x {h} = {w * h} pixels, "
                                  f"more than the {MAX_IMAGE_PIXELS} an image may have "
                                  f"(refused before decoding)")
    return ImageInfo(kind, int(w), int(h))


def _mitsuba():
    """The mitsuba module with some variant active (Bitmap needs one)."""
    import mitsuba as mi
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    return mi


def _check_complete(data: bytes, kind: str):
    """Reject truncation that the decoders would only warn about."""
    if kind == "jpeg":
        sos = data.rfind(b"\xff\xda")
        if sos < 0 or data.rfind(b"\xff\xd9") < sos:
            return "JPEG data is truncated (no end-of-image marker after the scan)"
    elif kind == "png":
        if data.rfind(b"IEND") < 0:
            return "PNG data is truncated (no IEND chunk)"
    elif kind == "exr":
        return _exr_header_problem(data)
    return None


def _exr_header_problem(b: bytes):
    """Walk every OpenEXR header attribute: each must fit the data, the list must end.

    OpenEXR allocates an attribute's declared size before reading it, so one
    corrupt size field could ask for gigabytes; this check runs first.
    """
    i, n = 8, len(b)
    while True:
        j = b.find(b"\0", i, i + 256)
        if j < 0:
            return "EXR header is truncated or corrupt (attribute name)"
        if j == i:
            return None                      # the empty name ends the header
        k = b.find(b"\0", j + 1, j + 257)
        if k < 0 or k + 5 > n:
            return "EXR header is truncated or corrupt (attribute type)"
        (size,) = struct.unpack("<i", b[k + 1:k + 5])
        if size < 0 or k + 5 + size > n:
            return (f"EXR header is corrupt: attribute {b[i:j]!r} claims {size} bytes, "
                    f"the image holds {n}")
        i = k + 5 + size


def decode_image(data: bytes, *, file=None, path=None, member=None, expect=None):
    """Decode one image to a host array ``[H, W, 3]`` of its stored values.

    Returns ``uint8`` / ``uint16`` arrays for gamma-encoded integer images and
    ``float16`` / ``float32`` arrays for linear ones (feed a list of them to
    :func:`to_linear`).  This is the I/O boundary: the array comes from the
    image library.  Any decoding failure raises :class:`BTFError` naming
    ``path`` and ``member``.

    Parameters
    ----------
    data : bytes
        The whole image file (checked for truncation before decoding).
    file : str, optional
        A file that holds exactly ``data`` (an image-folder member); without
        it the bytes go through a temporary file.  Mitsuba's decoders report
        truncated files cleanly only when reading from a file, so no
        :class:`mitsuba.MemoryStream` is used here.
    expect : (width, height), optional
        The size the image must have (the BTF's resolution): checked against
        the header before anything is decoded.

    Example
    -------
    >>> from pwt_mitsuba import compute as C
    >>> a = decode_image(encode_images(C.full((1, 3, 4, 3), 1.0), "png")[0])
    >>> a.shape, a.dtype.name, int(a[0, 0, 0])
    ((3, 4, 3), 'uint8', 255)
    """
    import numpy as np
    info = image_info(data, path=path, member=member)
    if expect is not None and (info.width, info.height) != tuple(expect):
        raise _fail(path, member, f"{info.kind.upper()} header gives {info.width} x "
                                  f"{info.height} pixels, expected {expect[0]} x {expect[1]}")
    problem = _check_complete(data, info.kind)
    if problem:
        raise _fail(path, member, problem)
    mi = _mitsuba()
    tmp = None
    try:
        if file is None:
            fd, tmp = tempfile.mkstemp(suffix=KINDS[info.kind], prefix="pwt-img-")
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            file = tmp
        bmp = mi.Bitmap(os.fspath(file))
        a = np.array(bmp)
    except OSError as e:
        raise _fail(path, member, f"cannot stage image for decoding: {e.strerror or e}") from None
    except Exception as e:   # the decoders raise RuntimeError with their own message
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        if tmp is not None:
            msg = msg.replace(tmp, "<image>")
        raise _fail(path, member, f"cannot decode {info.kind.upper()} image ({msg})") from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.remove(tmp)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[0] != info.height or a.shape[1] != info.width:
        raise _fail(path, member, f"decodes to {a.shape[1]} x {a.shape[0]} pixels, "
                                  f"header says {info.width} x {info.height}")
    ch = a.shape[2]
    if ch in (1, 2):          # Y, YA
        a = np.repeat(a[:, :, :1], 3, axis=2)
    elif ch >= 3:             # RGB, RGBA (extra channels dropped)
        a = a[:, :, :3]
    if a.dtype not in (np.uint8, np.uint16, np.float16, np.float32):
        raise _fail(path, member, f"unsupported sample type {a.dtype}")
    return np.ascontiguousarray(a)


def to_linear(images) -> "C.TensorXf":
    """Stack decoded images into a linear float32 tensor ``[n, H, W, 3]``.

    Integer images become ``(value / max) ** 2.2`` (computed in Dr.Jit for
    the whole stack at once); float images are kept as stored.  All images
    must have the same size (checked by the callers, which know the names).

    Example
    -------
    >>> import numpy as np
    >>> t = to_linear([np.full((1, 1, 3), 128, np.uint8)])
    >>> round(float(t.array[0]), 6) == round((128 / 255) ** 2.2, 6)
    True
    """
    import numpy as np
    images = list(images)
    if not images:
        raise ValueError("to_linear needs at least one image")
    stack = np.stack(images).astype(np.float32, copy=False)   # I/O boundary: host -> tensor
    scale = [1.0 / 255.0 if a.dtype == np.uint8 else 1.0 / 65535.0 if a.dtype == np.uint16
             else 0.0 for a in images]
    t = C.from_numpy(stack)
    if not any(scale):
        return t
    s = C.tensor(scale, (len(images), 1, 1, 1))
    gamma = dr.power(t * s, GAMMA)
    if all(scale):
        out = gamma
    else:
        out = dr.select(s > 0.0, gamma, t)
    dr.eval(out)
    return out


def normalise_format(image_format: str) -> str:
    """``'jpg'``/``'jpeg'``/``'png'``/``'exr'``/``'hdr'`` -> the kind name, else ValueError.

    Example
    -------
    >>> normalise_format("JPG")
    'jpeg'
    """
    f = str(image_format).lower().lstrip(".")
    f = {"jpg": "jpeg", "rgbe": "hdr"}.get(f, f)
    if f not in KINDS:
        raise ValueError(f"unknown image format {image_format!r}; use jpg, png, exr or hdr")
    return f


def encode_images(t, image_format: str, *, quality: int = 95, dtype: str = "float16",
                  path=None) -> list:
    """Encode a linear tensor ``[n, H, W, 3]`` into ``n`` image files (bytes each).

    * ``'jpeg'`` / ``'png'``: 8 bit, gamma 2.2, values **clamped to [0, 1]**
      first: ``round(clip(x, 0, 1) ** (1 / 2.2) * 255)``; ``quality`` (1-100)
      is the JPEG quality;
    * ``'exr'``: linear, lossless ``dtype`` = ``'float16'`` (values beyond half
      range raise :class:`BTFError`) or ``'float32'``;
    * ``'hdr'``: Radiance RGBE, linear (about 1 % relative precision; negative
      values become 0, which RGBE cannot store).

    The conversion runs in Dr.Jit on the whole stack; each image is then
    written by :class:`mitsuba.Bitmap` into memory.
    """
    import numpy as np
    kind = normalise_format(image_format)
    mi = _mitsuba()
    if kind in ("jpeg", "png"):
        q = dr.round(dr.power(dr.clip(t, 0.0, 1.0), 1.0 / GAMMA) * 255.0)
        dr.eval(q)
        host = C.to_numpy(q, "uint8")
    elif kind == "exr":
        if dtype not in ("float16", "float32"):
            raise BTFError(path, f"unsupported EXR dtype {dtype!r}; use float16 or float32")
        if dtype == "float16":
            m = dr.max(dr.abs(t.array), axis=None)[0] if dr.width(t.array) else 0.0
            if m > HALF_MAX:
                raise BTFError(path, f"values up to {m:g} exceed float16 range; "
                                     f"write EXR with dtype='float32'")
        host = C.to_numpy(t, dtype)
    else:
        q = dr.maximum(t, 0.0)
        dr.eval(q)
        host = C.to_numpy(q, "float32")
    fmt = {"jpeg": mi.Bitmap.FileFormat.JPEG, "png": mi.Bitmap.FileFormat.PNG,
           "exr": mi.Bitmap.FileFormat.OpenEXR, "hdr": mi.Bitmap.FileFormat.RGBE}[kind]
    out = []
    for a in host:       # one library call per image (the boundary), not per pixel
        bmp = mi.Bitmap(np.ascontiguousarray(a), mi.Bitmap.PixelFormat.RGB)
        stream = mi.MemoryStream()
        if kind == "jpeg":
            bmp.write(stream, fmt, int(quality))
        else:
            bmp.write(stream, fmt)
        out.append(stream.raw_buffer())
    return out
