"""UBO2003 / ATRIUM BTFs: a zip archive, or a folder, of one image per (view, light).

Two formats share this module:

* ``ubo2003-zip`` -- a ``.zip`` whose members are named
  ``... tlTTT plPPP tvTTT pvPPP.ext`` (see :mod:`.ubo_names`), as the Bonn
  UBO2003 and ATRIUM databases ship them.  Members may be 8-bit JPEG (the
  original data), PNG, OpenEXR or Radiance ``.hdr`` (ATRIUM HDR);
* ``image-folder`` -- a folder (searched recursively) of such images.

Reading (value conventions in :mod:`.images`): JPEG and PNG values are decoded
with gamma 2.2, ``(v / 255) ** 2.2`` (not the sRGB curve); EXR and HDR values
are linear and kept as stored.  The direction tables come from the names:
views and lights each sorted by theta, then phi (the UBO index order; a set
equal to :meth:`Directions.ubo81` is that table).  Opening builds an index of
the members and reads every image *header* -- missing or duplicate
(tl, pl, tv, pv) images and images of different sizes are reported right
away -- but decodes no pixels; :meth:`view` decodes only the images of one
view.  Row 0 of a view tensor is the top row of the images.

Writing (:func:`write_ubo2003_zip`, :func:`write_image_folder`, re-exported here
from :mod:`pwt_mitsuba.formats.ubo2003_writer`): one image per (view, light), named
``tvTTT_pvPPP/NNNNN tlTTT plPPP tvTTT pvPPP.ext`` with angles rounded to
integer degrees (two directions that round alike raise :class:`BTFError`);
``image_format`` 'jpg' (default for zips; 8 bit, gamma 2.2, ``quality``),
'png' (8 bit, gamma 2.2), 'exr' (default for folders; linear half or float,
``dtype``) or 'hdr' (RGBE).  8-bit formats clamp values to [0, 1].

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((3, 4, 4, 3), 0.25), d, d, 4, 4, name="grey")
>>> p = os.path.join(tempfile.mkdtemp(), "grey.zip")
>>> write_ubo2003_zip(b, p, image_format="png")
>>> r = open_ubo2003_zip(p)
>>> r.format, r.n_views, r.n_lights, r.view_dirs.theta
('ubo2003-zip', 3, 3, (0.0, 45.0, 45.0))
>>> abs(float(r.view(1).array[0]) - 0.25) < 0.005
True
"""

from __future__ import annotations

import os
import zipfile
import zlib

from .. import limits as L
from ..btf import BTF
from ..directions import Directions
from ..errors import BTFError
from .images import decode_image, image_info, to_linear
from .ubo2003_writer import write_image_folder, write_ubo2003_zip
from .ubo_names import format_key, parse_ubo_name

__all__ = ["UBOImageSet", "UBO2003Zip", "ImageFolder", "open_ubo2003_zip",
           "open_image_folder", "write_ubo2003_zip", "write_image_folder", "sniff_zip",
           "sniff_folder"]

_ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")
_HEAD = 4096
#: an image's size must appear within this many bytes (headers are kilobytes; EXR
#: previews and JPEG EXIF / ICC segments some hundred)
_HEAD_MAX = 4 << 20
#: the most bytes an image file of W x H pixels needs: uncompressed float32 RGBA
#: (OpenEXR) is 16 per pixel; plus headers, offset tables, thumbnails
_MAX_BYTES_PER_PIXEL = 16
_HEADER_SLACK = 4 << 20
_LIST = 5          # how many names an error message lists


def _listing(items) -> str:
    items = list(items)
    shown = ", ".join(items[:_LIST])
    return shown + (f" and {len(items) - _LIST} more" if len(items) > _LIST else "")


def _directions(pairs) -> Directions:
    """(theta, phi) pairs -> Directions ordered by theta, then phi (UBO order)."""
    order = sorted(set(pairs))
    d = Directions(tuple(t for t, _ in order), tuple(p for _, p in order))
    u = Directions.ubo81()
    if len(d) == len(u) and d.theta == u.theta and d.phi == u.phi:
        return u
    return d


class UBOImageSet(BTF):
    """A BTF stored as one UBO-named image per (view, light).

    Subclasses provide the member list and :meth:`_read_member`; this class
    builds and checks the index and decodes views.
    """

    def __init__(self, path, members, *, name, kind_word):
        self.path = path          # named by errors raised while checking the headers
        keys = {}
        for m in members:
            k = parse_ubo_name(m)
            if k is not None:
                keys.setdefault(k.angles, []).append(m)
        if not keys:
            few = _listing(repr(m) for m in members) if members else "none"
            raise BTFError(path, f"{kind_word} holds no images named with the UBO pattern "
                                 f"'... tlTTT plPPP tvTTT pvPPP.jpg|png|exr|hdr' "
                                 f"(members: {few})")
        dups = {a: ms for a, ms in keys.items() if len(ms) > 1}
        if dups:
            desc = _listing(f"{format_key(*a)} ({' and '.join(repr(m) for m in sorted(ms))})"
                            for a, ms in sorted(dups.items()))
            raise BTFError(path, f"duplicate image(s) for {len(dups)} (light, view) "
                                 f"pair(s): {desc}")
        views = _directions((a[2], a[3]) for a in keys)
        L.check_directions(path, f"{kind_word}: views", len(views))
        lights = _directions((a[0], a[1]) for a in keys)
        L.check_directions(path, f"{kind_word}: lights", len(lights))
        total = len(views) * len(lights)
        if len(keys) != total:
            # every key is one of the views x lights pairs and no pair repeats, so
            # exactly total - len(keys) are missing; list the first few in index
            # order (a scan that stops after at most len(keys) + _LIST pairs)
            first = []
            for tv, pv in zip(views.theta, views.phi):
                for tl, pl in zip(lights.theta, lights.phi):
                    if (tl, pl, tv, pv) not in keys:
                        first.append(format_key(tl, pl, tv, pv))
                        if len(first) == _LIST:
                            break
                if len(first) == _LIST:
                    break
            n_missing = total - len(keys)
            more = f" and {n_missing - len(first)} more" if n_missing > len(first) else ""
            raise BTFError(path, f"{n_missing} image(s) missing of the "
                                 f"{len(views)} views x {len(lights)} lights = "
                                 f"{total}: {', '.join(first)}{more}")
        table = [[keys[(tl, pl, tv, pv)][0] for tl, pl in zip(lights.theta, lights.phi)]
                 for tv, pv in zip(views.theta, views.phi)]
        self._table = table
        width, height, kinds = self._check_headers(path, table)
        super().__init__(path=path, name=name, width=width, height=height,
                         view_dirs=views, light_dirs=lights, cosine_included=True,
                         meta={"image_kinds": sorted(kinds),
                               "images": len(views) * len(lights)})

    # -- member access (subclasses) -----------------------------------------
    def _read_member(self, member: str, n: int | None = None, *, limit=None) -> bytes:
        """The member's bytes (the first ``n`` at least when ``n`` is given); more
        than ``limit`` bytes is an error."""
        raise NotImplementedError

    def _member_file(self, member: str):
        """A file holding the member's bytes, or ``None`` (zip members)."""
        return None

    # -- checks and decoding --------------------------------------------------
    def _member_size(self, member: str) -> int:
        """The member's size in bytes (as its archive or file system says)."""
        raise NotImplementedError

    def _check_headers(self, path, table):
        """Read every image header: same size everywhere (no pixels decoded).

        Headers are read from growing prefixes (at most ``_HEAD_MAX`` bytes); the
        first one fixes the resolution, which must give a view of at most
        ``MAX_VIEW_BYTES`` as float32 and bounds every member's size.
        """
        first = None
        kinds = set()
        n_lights = len(table[0])
        max_bytes = None
        for row in table:
            for m in row:
                size = self._member_size(m)
                if max_bytes is not None and size > max_bytes:
                    raise BTFError(path, f"member {m!r} is {size} bytes, more than any "
                                         f"{first[1].width} x {first[1].height} image needs "
                                         f"({max_bytes} bytes)")
                n = _HEAD
                while True:
                    head = self._read_member(m, n)
                    done = len(head) < n
                    info = image_info(head, path=path, member=m, complete=done)
                    if info is not None:
                        break
                    if n >= _HEAD_MAX:
                        raise BTFError(path, f"member {m!r}: no image size within its first "
                                             f"{_HEAD_MAX} bytes")
                    n = min(8 * n, _HEAD_MAX)
                kinds.add(info.kind)
                if first is None:
                    first = (m, info)
                    px = info.width * info.height
                    L.check_view(path, n_lights, info.width, info.height,
                                 what=f"pixels of {m!r}")
                    max_bytes = _MAX_BYTES_PER_PIXEL * px + _HEADER_SLACK
                    if size > max_bytes:
                        raise BTFError(path, f"member {m!r} is {size} bytes, more than any "
                                             f"{info.width} x {info.height} image needs "
                                             f"({max_bytes} bytes)")
                elif (info.width, info.height) != (first[1].width, first[1].height):
                    raise BTFError(path, f"member {m!r} is {info.width} x {info.height} "
                                         f"pixels, but {first[0]!r} is "
                                         f"{first[1].width} x {first[1].height}")
        self._max_member_bytes = max_bytes
        return first[1].width, first[1].height, kinds

    def _read_view(self, i):
        images = []
        for m in self._table[i]:
            a = decode_image(self._read_member(m, limit=self._max_member_bytes),
                             file=self._member_file(m), path=self.path, member=m,
                             expect=(self.width, self.height))
            if a.shape[:2] != (self.height, self.width):
                raise BTFError(self.path, f"member {m!r} is {a.shape[1]} x {a.shape[0]} "
                                          f"pixels, expected {self.width} x {self.height}")
            images.append(a)
        return to_linear(images)

    def member(self, view: int, light: int) -> str:
        """Name of the image of (view, light)."""
        return self._table[view][light]


class UBO2003Zip(UBOImageSet):
    """Reader of UBO2003 / ATRIUM ``.zip`` archives (format ``ubo2003-zip``)."""

    format = "ubo2003-zip"

    def __init__(self, path):
        path = os.fspath(path)
        try:
            self._zip = zipfile.ZipFile(path, "r")
        except FileNotFoundError:
            raise BTFError(path, "no such file") from None
        except OSError as e:
            raise BTFError(path, f"cannot open: {e.strerror or e}") from None
        except (zipfile.BadZipFile, ValueError, EOFError, NotImplementedError) as e:
            raise BTFError(path, f"not a readable zip archive ({e})") from None
        try:
            members = [z.filename for z in self._zip.infolist()
                       if z.filename and not z.is_dir()]   # a corrupt entry can have no name
            _check_member_sizes(path, self._zip.infolist())
            name = os.path.splitext(os.path.basename(path))[0]
            super().__init__(path, members, name=name, kind_word="zip archive")
        except BaseException:
            self._zip.close()
            raise

    def _member_size(self, member):
        return self._zip.getinfo(member).file_size

    def _read_member(self, member, n=None, *, limit=None):
        if n is None and limit is not None and self._member_size(member) > limit:
            raise BTFError(self.path, f"member {member!r} is {self._member_size(member)} "
                                      f"bytes, more than any {self.width} x {self.height} "
                                      f"image needs ({limit} bytes)")
        try:
            with self._zip.open(member) as f:
                return f.read() if n is None else f.read(n)
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError,
                NotImplementedError, RuntimeError) as e:
            raise BTFError(self.path, f"member {member!r} cannot be read from the "
                                      f"archive ({e})") from None

    def close(self):
        self._zip.close()


class ImageFolder(UBOImageSet):
    """Reader of a folder (recursive) of UBO-named images (format ``image-folder``)."""

    format = "image-folder"

    def __init__(self, path):
        path = os.fspath(path)
        if not os.path.isdir(path):
            raise BTFError(path, "not a folder")
        self._root = path
        members = []
        for dirpath, dirnames, filenames in os.walk(path):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            rel = os.path.relpath(dirpath, path)
            for f in sorted(filenames):
                if not f.startswith("."):
                    members.append(f if rel == "." else f"{rel}/{f}".replace(os.sep, "/"))
        name = os.path.basename(os.path.normpath(path))
        super().__init__(path, members, name=name, kind_word="folder")

    def _member_file(self, member):
        return os.path.join(self._root, *member.split("/"))

    def _member_size(self, member):
        # only regular files are opened: a FIFO (or device) named like an image would
        # block (or never end) when read
        return L.check_regular_file(self._member_file(member), f"member {member!r}",
                                    report=self.path).st_size

    def _read_member(self, member, n=None, *, limit=None):
        size = self._member_size(member)
        if n is None and limit is not None and size > limit:
            raise BTFError(self.path, f"member {member!r} is {size} bytes, more than any "
                                      f"{self.width} x {self.height} image needs "
                                      f"({limit} bytes)")
        try:
            with open(self._member_file(member), "rb") as f:
                data = f.read(n if n is not None else (limit + 1 if limit else -1))
        except OSError as e:
            raise BTFError(self.path, f"member {member!r} cannot be read: "
                                      f"{e.strerror or e}") from None
        if n is None and limit is not None and len(data) > limit:
            raise BTFError(self.path, f"member {member!r} grew to more than {limit} bytes "
                                      f"while being read")
        return data


#: zip compression methods read: stored and deflate (bzip2 / LZMA members could expand
#: to gigabytes before their size is known, and no BTF archive uses them)
_ZIP_METHODS = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)
_METHOD_NAMES = {zipfile.ZIP_BZIP2: "bzip2", zipfile.ZIP_LZMA: "LZMA", 9: "deflate64",
                 93: "zstd", 95: "xz", 98: "PPMd", 99: "AES encrypted"}

#: the largest expansion deflate can give (about 1032:1), with some slack
_DEFLATE_MAX_RATIO = 1100


def _check_member_sizes(path, infos):
    """Sizes in the zip directory must fit the archive: zipfile would otherwise allocate
    what a corrupt size field claims before finding out."""
    size = os.path.getsize(path)
    for z in infos:
        if z.compress_type not in _ZIP_METHODS:
            raise BTFError(path, f"member {z.filename!r} is compressed with method "
                                 f"{z.compress_type} ({_METHOD_NAMES.get(z.compress_type, 'unknown')}); "
                                 f"only stored (0) and deflate (8) members are read")
        if z.header_offset + z.compress_size > size:
            raise BTFError(path, f"member {z.filename!r} claims {z.compress_size} bytes at "
                                 f"offset {z.header_offset}, beyond the archive's {size} bytes")
        stored = z.compress_type == zipfile.ZIP_STORED
        if (stored and z.file_size != z.compress_size) or \
                z.file_size > _DEFLATE_MAX_RATIO * z.compress_size + 1024:
            raise BTFError(path, f"member {z.filename!r} claims {z.file_size} bytes from "
                                 f"{z.compress_size} stored bytes (corrupt zip directory)")


def open_ubo2003_zip(path) -> UBO2003Zip:
    """Open a UBO2003 / ATRIUM zip archive (JPEG, PNG, EXR or HDR members)."""
    return UBO2003Zip(path)


def open_image_folder(path) -> ImageFolder:
    """Open a folder of UBO-named images (searched recursively)."""
    return ImageFolder(path)


# -- detection -----------------------------------------------------------------
def sniff_zip(path, head) -> bool:
    """A zip archive.  Any zip: ``ubo2003-zip`` is sniffed after every format with a
    signature (:data:`pwt_mitsuba.formats.registry.FORMATS`), so a zip that none of
    them claims -- UBO-named members or not -- gets this reader's clear error message."""
    return head is not None and head.startswith(_ZIP_SIGNATURES)


def sniff_folder(path, head) -> bool:
    """A folder holding at least one UBO-named image (searched recursively)."""
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = [d for d in dirnames if not d.startswith(".")]
        if any(parse_ubo_name(f) is not None for f in filenames):
            return True
    return False
