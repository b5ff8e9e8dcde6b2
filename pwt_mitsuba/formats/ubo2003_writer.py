"""Writing UBO2003 / ATRIUM BTFs: a zip archive, or a folder, of one image per (view, light).

The readers are :mod:`pwt_mitsuba.formats.ubo2003`, which re-exports both writers
(import them from there).  One image per (view, light), named
``tvTTT_pvPPP/NNNNN tlTTT plPPP tvTTT pvPPP.ext`` with angles rounded to integer
degrees (two directions that round alike raise :class:`BTFError`); ``image_format``
'jpg' (default for zips; 8 bit, gamma 2.2, ``quality``), 'png' (8 bit, gamma 2.2),
'exr' (default for folders; linear half or float, ``dtype``) or 'hdr' (RGBE).
8-bit formats clamp values to [0, 1].
"""

from __future__ import annotations

import os
import zipfile

from ..atomic import atomic_output
from ..btf import BTF
from ..directions import Directions
from ..errors import BTFError
from .images import KINDS, encode_images, normalise_format
from .ubo_names import format_ubo_name, ubo_degrees

__all__ = ["write_ubo2003_zip", "write_image_folder"]


def _integer_names(dirs: Directions, what: str, path):
    """Integer-degree (theta, phi) per direction; error when two coincide."""
    seen = {}
    out = []
    for i, (t, p) in enumerate(zip(dirs.theta, dirs.phi)):
        key = (int(round(t)), ubo_degrees(p))
        if key in seen:
            j = seen[key]
            raise BTFError(path, f"{what} directions {j} (theta={dirs.theta[j]:g}, "
                                 f"phi={dirs.phi[j]:g}) and {i} (theta={t:g}, phi={p:g}) "
                                 f"both round to theta={key[0]}, phi={key[1]}: UBO image "
                                 f"names hold integer degrees")
        seen[key] = i
        out.append(key)
    return out


def _writer_options(path, image_format, quality, dtype):
    """Validate writer options -> (kind, quality, dtype)."""
    try:
        kind = normalise_format(image_format)
    except ValueError as e:
        raise BTFError(path, str(e)) from None
    if quality is not None and kind != "jpeg":
        raise BTFError(path, f"option quality applies to JPEG only, not {kind.upper()}")
    if dtype is not None and kind != "exr":
        raise BTFError(path, f"option dtype applies to EXR only, not {kind.upper()}")
    if quality is None:
        quality = 95
    try:
        quality = int(quality)
    except (TypeError, ValueError):
        raise BTFError(path, f"quality must be an integer 1-100, not {quality!r}") from None
    if not 1 <= quality <= 100:
        raise BTFError(path, f"quality must be in 1-100, not {quality}")
    dtype = "float16" if dtype is None else str(dtype)
    if dtype not in ("float16", "float32"):
        raise BTFError(path, f"unsupported EXR dtype {dtype!r}; use float16 or float32")
    return kind, quality, dtype


def _image_writer(btf: BTF, path, image_format, quality, dtype):
    """Check options and names up front; returns ``kind`` and ``write(emit, progress)``.

    ``write`` encodes every view of ``btf`` and hands ``(member name, bytes)``
    to ``emit``, calling ``progress()`` after each view.
    """
    kind, quality, dtype = _writer_options(path, image_format, quality, dtype)
    views = _integer_names(btf.view_dirs, "view", path)
    lights = _integer_names(btf.light_dirs, "light", path)
    ext = KINDS[kind]
    nl = btf.n_lights

    def write(emit, progress):
        for v, (tv, pv) in enumerate(views):
            datas = encode_images(btf.view(v), kind, quality=quality, dtype=dtype, path=path)
            for l, ((tl, pl), data) in enumerate(zip(lights, datas)):
                emit(format_ubo_name(v * nl + l, tl, pl, tv, pv, ext), data)
            if progress is not None:
                progress()
    return kind, write


def write_ubo2003_zip(btf: BTF, path, *, image_format: str = "jpg", quality=None,
                      dtype=None, progress=None, inputs=()) -> None:
    """Write ``btf`` as a UBO2003-style zip: one image per (view, light).

    Parameters
    ----------
    btf : BTF
        Any BTF; views are read one at a time.
    path : str
        Output ``.zip`` (written under a temporary name, renamed when complete).
    image_format : {"jpg", "png", "exr", "hdr"}
        Member type: 8-bit gamma-2.2 JPEG (default) or PNG -- both clamp to
        [0, 1] --, linear OpenEXR, or Radiance RGBE.
    quality : int, optional
        JPEG quality 1-100 (default 95); JPEG only.
    dtype : {"float16", "float32"}, optional
        EXR sample type (default float16, lossless at half precision); EXR only.
    progress : callable, optional
        Called once per view written.

    Example
    -------
    >>> import tempfile, os, zipfile
    >>> from pwt_mitsuba import compute as C
    >>> from pwt_mitsuba.btf import FunctionBTF
    >>> from pwt_mitsuba.directions import Directions
    >>> d = Directions.from_rings(((0.0, 1, 0.0),))
    >>> p = os.path.join(tempfile.mkdtemp(), "one.zip")
    >>> write_ubo2003_zip(FunctionBTF(lambda i: C.full((1, 2, 2, 3), 0.5), d, d, 2, 2), p)
    >>> zipfile.ZipFile(p).namelist()
    ['tv000_pv000/00000 tl000 pl000 tv000 pv000.jpg']
    """
    kind, write = _image_writer(btf, path, image_format, quality, dtype)
    # JPEG / PNG are compressed already: store them; deflate EXR / HDR
    method = zipfile.ZIP_STORED if kind in ("jpeg", "png") else zipfile.ZIP_DEFLATED
    with atomic_output(path, inputs=[btf.path] + list(inputs)) as tmp:
        with zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
            def emit(name, data):
                info = zipfile.ZipInfo(name, date_time=(2003, 1, 1, 0, 0, 0))
                info.compress_type = method
                zf.writestr(info, data)
            write(emit, progress)


def write_image_folder(btf: BTF, path, *, image_format: str = "exr", quality=None,
                       dtype=None, progress=None, inputs=()) -> None:
    """Write ``btf`` as a folder of UBO-named images (EXR by default).

    The folder is built under a temporary name next to ``path`` and renamed
    when complete; options as in :func:`write_ubo2003_zip`, but
    ``image_format`` defaults to ``'exr'`` (linear, half precision).

    Example
    -------
    >>> import tempfile, os
    >>> from pwt_mitsuba import compute as C
    >>> from pwt_mitsuba.btf import FunctionBTF
    >>> from pwt_mitsuba.directions import Directions
    >>> d = Directions.from_rings(((30.0, 2, 0.0),))
    >>> p = os.path.join(tempfile.mkdtemp(), "set")
    >>> write_image_folder(FunctionBTF(lambda i: C.full((2, 2, 2, 3), 3.0), d, d, 2, 2), p)
    >>> sorted(os.listdir(p))
    ['tv030_pv000', 'tv030_pv180']
    >>> from pwt_mitsuba.formats.ubo2003 import open_image_folder
    >>> float(open_image_folder(p).view(1).array[0])
    3.0
    """
    _, write = _image_writer(btf, path, image_format, quality, dtype)
    with atomic_output(path, inputs=[btf.path] + list(inputs), directory=True) as tmp:
        def emit(name, data):
            target = os.path.join(tmp, *name.split("/"))
            os.makedirs(os.path.dirname(target), exist_ok=True)
            with open(target, "wb") as f:
                f.write(data)
        write(emit, progress)
