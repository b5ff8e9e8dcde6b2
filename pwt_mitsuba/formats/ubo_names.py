"""Image names of UBO2003 / ATRIUM BTFs: ``... tlTTT plPPP tvTTT pvPPP.ext``.

A UBO image name ends with the light's and the view's theta / phi in integer
degrees, three digits, zero padded, e.g.
``tv030_pv030/00008 tl000 pl000 tv030 pv030.jpg``.  Anything may precede the
four keys (folders, a running number), so the parser looks at the file's base
name only and finds each key on its own with a regular expression instead of
relying on fixed offsets.  Keys may appear in any order; each must appear
exactly once.  A decimal part (``tv023.5``) is accepted when reading, for
image sets made by other tools; the writer always emits integers.

Example
-------
>>> k = parse_ubo_name("tv030_pv030/00008 tl000 pl000 tv030 pv030.jpg")
>>> (k.tl, k.pl, k.tv, k.pv, k.ext)
(0.0, 0.0, 30.0, 30.0, '.jpg')
>>> parse_ubo_name("readme.txt") is None
True
>>> format_ubo_name(8, 0, 0, 30, 30, ".jpg")
'tv030_pv030/00008 tl000 pl000 tv030 pv030.jpg'
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple, Optional

__all__ = ["UBOKey", "parse_ubo_name", "format_ubo_name", "format_key", "ubo_degrees",
           "IMAGE_EXTENSIONS"]

#: image extensions a UBO-named member may have (lower case)
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".exr", ".hdr")

_KEYS = ("tl", "pl", "tv", "pv")
# a key, not glued to a preceding letter, then 1-3 digits (+ optional decimals),
# not followed by another digit
_KEY_RE = {k: re.compile(r"(?<![A-Za-z])" + k + r"(\d{1,3}(?:\.\d+)?)(?![\d.]*\d)")
           for k in _KEYS}


class UBOKey(NamedTuple):
    """The four angles of one UBO image name, in degrees, and its extension."""

    tl: float
    pl: float
    tv: float
    pv: float
    ext: str

    @property
    def light(self) -> tuple:
        """(theta, phi) of the light."""
        return (self.tl, self.pl)

    @property
    def view(self) -> tuple:
        """(theta, phi) of the view."""
        return (self.tv, self.pv)

    @property
    def angles(self) -> tuple:
        """(tl, pl, tv, pv): the identity of the image inside a BTF."""
        return (self.tl, self.pl, self.tv, self.pv)


def parse_ubo_name(name: str) -> Optional[UBOKey]:
    """Parse a member or file name; ``None`` when it is not a UBO image name.

    ``name`` may be a path with ``/`` or ``\\`` separators; only its base name
    is examined.  The extension must be one of :data:`IMAGE_EXTENSIONS`
    (any case), and each of ``tl pl tv pv`` must occur exactly once.

    Example
    -------
    >>> parse_ubo_name("UBO_WOOL/tv015_pv060/00123 tl075 pl345 tv015 pv060.JPG").light
    (75.0, 345.0)
    >>> parse_ubo_name("tl000 pl000 tv030.jpg") is None
    True
    """
    base = re.split(r"[/\\]", str(name))[-1]
    stem, ext = os.path.splitext(base)
    ext = ext.lower()
    if ext not in IMAGE_EXTENSIONS or base.startswith("."):
        return None
    vals = []
    for k in _KEYS:
        found = _KEY_RE[k].findall(stem)
        if len(found) != 1:
            return None
        vals.append(float(found[0]))
    return UBOKey(vals[0], vals[1], vals[2], vals[3], ext)


def ubo_degrees(angle: float) -> int:
    """An angle rounded to the integer degrees a UBO name holds (phi wrapped to [0, 360)).

    Example
    -------
    >>> ubo_degrees(359.6), ubo_degrees(22.4)
    (0, 22)
    """
    return int(round(float(angle))) % 360


def format_key(tl, pl, tv, pv) -> str:
    """The four keys as they appear in a name: ``'tlTTT plPPP tvTTT pvPPP'``.

    Integer-valued angles print as three digits; others keep their decimals
    (used in error messages about non-standard sets).

    Example
    -------
    >>> format_key(0, 0, 30, 30.0)
    'tl000 pl000 tv030 pv030'
    """
    def f(v):
        v = float(v)
        if v == int(v):
            return f"{int(v):03d}"
        return f"{int(v):03d}{repr(v - int(v))[1:]}"
    return f"tl{f(tl)} pl{f(pl)} tv{f(tv)} pv{f(pv)}"


def format_ubo_name(index: int, tl: int, pl: int, tv: int, pv: int, ext: str) -> str:
    """The member name the writers use: ``tvTTT_pvPPP/NNNNN tlTTT plPPP tvTTT pvPPP.ext``.

    One folder per view; ``index`` is the running image number (5 digits).

    Example
    -------
    >>> format_ubo_name(12, 15, 60, 0, 0, "exr")
    'tv000_pv000/00012 tl015 pl060 tv000 pv000.exr'
    """
    ext = ext if ext.startswith(".") else "." + ext
    return (f"tv{int(tv):03d}_pv{int(pv):03d}/{int(index):05d} "
            f"tl{int(tl):03d} pl{int(pl):03d} tv{int(tv):03d} pv{int(pv):03d}{ext}")
