"""The in-memory BTF model shared by every reader, writer, encoder and plugin.

A :class:`BTF` describes a measured (or generated) bidirectional texture
function and decodes **one view at a time**: a UBO2014 file decompresses to
~44 GB, so nothing here ever holds the whole BTF.

Data layout of :meth:`BTF.view` -- a float32 tensor ``[n_lights, height, width, 3]``:

* linear RGB values (JPEG inputs are decoded with gamma 2.2), never clamped;
* ``t[l, y, x, c]``: light ``l`` of :attr:`BTF.light_dirs`, texel row ``y`` and
  column ``x``. **Row orientation**: row ``y = 0`` is the first row stored in
  the file -- the top row of an image file, and row ``y = 0`` of UBO2014's
  ``xy = y * W + x`` indexing (like btflib and pysmtb; unlike ``btf.hh``, which
  flips rows on load).  Column ``x`` runs along the +x (u) axis of the
  direction frame;
* a value is the radiance toward the view under a distant light of unit
  irradiance measured perpendicular to the light, so when
  :attr:`BTF.cosine_included` is true it already contains cos(theta_light).

Two helpers on view tensors live here because :class:`BTF` uses them:
:func:`gather_texels` (a few texels of a view, for :meth:`BTF.texels`) and
:func:`describe_nonfinite` (where the first NaN / Inf of a view is, the message of
:meth:`BTF.view`'s error; :mod:`pwt_mitsuba.sanitize` re-exports it).

Example
-------
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 4, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((5, 2, 3, 3), 0.5), d, d, 3, 2, name="grey")
>>> b.view(0).shape, b.n_views, b.n_lights
((5, 2, 3, 3), 5, 5)
"""

from __future__ import annotations

import abc
import os

import drjit as dr

from . import compute as C
from .directions import Directions
from .errors import BTFError

__all__ = ["BTF", "FunctionBTF", "TensorBTF", "gather_texels", "count_nonfinite",
           "first_nonfinite", "describe_nonfinite"]


# -- helpers on view tensors ---------------------------------------------------------
def gather_texels(view, index: list):
    """Texels ``index`` (flat ``y * W + x``) of a view tensor ``[n_lights, H, W, 3]``:
    a tensor ``[n_lights, len(index), 3]``."""
    nl, h, w, c = view.shape
    s = len(index)
    lane = dr.arange(C.UInt32, nl * s * c)
    texel = dr.gather(C.UInt32, C.UInt32(index), (lane // c) % s)
    src = ((lane // (s * c)) * (h * w) + texel) * c + lane % c
    return C.TensorXf(dr.gather(C.Float, view.array, src), shape=(nl, s, c))


def count_nonfinite(t) -> int:
    """Number of NaN / Inf elements of tensor ``t``."""
    if dr.width(t.array) == 0:
        return 0
    return int(dr.count(~dr.isfinite(t.array))[0])


def first_nonfinite(t):
    """Flat index of the first NaN / Inf element of ``t``, or ``None``."""
    bad = ~dr.isfinite(t.array)
    idx = dr.compress(bad)
    if dr.width(idx) == 0:
        return None
    return int(idx[0])


def describe_nonfinite(btf: BTF, i: int, t) -> str:
    """Problem text for view ``i`` of ``btf`` (tensor ``t`` [lights, H, W, 3]) holding NaN/Inf."""
    n = count_nonfinite(t)
    k = first_nonfinite(t)
    vd, ld = btf.view_dirs, btf.light_dirs
    where = f"view {i} (theta={vd.theta[i]:g}, phi={vd.phi[i]:g}) holds {n} NaN or Inf value(s)"
    if k is None or len(t.shape) != 4:
        return where
    _, h, w, c = t.shape
    ch, x, y, li = k % c, (k // c) % w, (k // (c * w)) % h, k // (c * w * h)
    return (f"{where}; the first at light {li} (theta={ld.theta[li]:g}, phi={ld.phi[li]:g}), "
            f"texel x={x}, y={y}, channel {ch}")


# -- the model ------------------------------------------------------------------------
class BTF(abc.ABC):
    """Abstract BTF: metadata plus per-view decoding.

    Subclasses implement :meth:`_read_view` and set the attributes in
    ``__init__`` by calling ``super().__init__``.
    """

    #: short name of the on-disk format ("rawbtf", "ubo2003-zip", "ubo2014-dfmf", ...)
    format: str = "memory"

    def __init__(self, *, path, name: str, width: int, height: int,
                 view_dirs: Directions, light_dirs: Directions,
                 cosine_included: bool = True, meta: dict | None = None):
        self.path = None if path is None else os.fspath(path)
        self.name = str(name)
        self.width = int(width)
        self.height = int(height)
        self.view_dirs = view_dirs
        self.light_dirs = light_dirs
        self.cosine_included = bool(cosine_included)
        self.meta = dict(meta or {})
        if self.width <= 0 or self.height <= 0:
            raise BTFError(self.path, f"image size {self.width} x {self.height} is empty")

    # -- sizes ----------------------------------------------------------------
    @property
    def n_views(self) -> int:
        return len(self.view_dirs)

    @property
    def n_lights(self) -> int:
        return len(self.light_dirs)

    @property
    def view_shape(self) -> tuple:
        """Shape of one view tensor: (n_lights, height, width, 3)."""
        return (self.n_lights, self.height, self.width, 3)

    # -- data -----------------------------------------------------------------
    def view(self, i: int, check_finite: bool = True):
        """Decode view ``i``: float32 tensor ``[n_lights, height, width, 3]``.

        Raises :class:`BTFError` when the stored data is corrupt, has the wrong
        shape, or holds NaN / Inf values.  ``check_finite=False`` skips the last
        check (it waits for the compute backend); a caller that passes it must
        check the values itself and call ``view(i)`` for the error message, as
        the PWT encoder does, folding the check into its own statistics.
        """
        i = self._view_index(i)
        t = self._read_view(i)
        if tuple(t.shape) != self.view_shape:
            raise BTFError(self.path, f"view {i} decodes to shape {tuple(t.shape)}, "
                                      f"expected {self.view_shape}")
        if check_finite and not C.all_finite(t):
            raise BTFError(self.path, describe_nonfinite(self, i, t))
        return t

    def _view_index(self, i) -> int:
        """``i`` as a view index; ``IndexError`` outside ``[0, n_views)``."""
        i = int(i)
        if not 0 <= i < self.n_views:
            raise IndexError(f"view index {i} out of range [0, {self.n_views})")
        return i

    def texels(self, i: int, index: list):
        """Texels ``index`` (flat ``y * width + x``) of view ``i``: a float32 tensor
        ``[n_lights, len(index), 3]``, checked like :meth:`view`.

        This default decodes the view; readers that can read a few texels for less
        (UBO2014 factors) override it.  Used by :mod:`pwt_mitsuba.sampling`.
        """
        return gather_texels(self.view(i), index)

    def views(self):
        """Iterate over ``(index, tensor)`` for every view, decoding one at a time."""
        for i in range(self.n_views):
            yield i, self.view(i)

    @abc.abstractmethod
    def _read_view(self, i: int):
        """Decode view ``i`` without validation (subclasses)."""

    # -- summary --------------------------------------------------------------
    def summary(self) -> dict:
        """Metadata as a JSON-ready dict (no pixel data is decoded)."""
        return {
            "format": self.format,
            "name": self.name,
            "path": self.path,
            "width": self.width,
            "height": self.height,
            "n_views": self.n_views,
            "n_lights": self.n_lights,
            "cosine_included": self.cosine_included,
            "view_dirs": self.view_dirs.to_json(),
            "light_dirs": self.light_dirs.to_json(),
        }

    def close(self):
        """Release file handles (no-op by default; readers override it, idempotently)."""

    def __del__(self):
        # readers own open files: release them when the object goes away (a reader whose
        # constructor failed may lack its attributes, hence the guard)
        try:
            self.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return (f"<{type(self).__name__} {self.name!r} format={self.format} "
                f"{self.width}x{self.height} views={self.n_views} lights={self.n_lights}>")


class FunctionBTF(BTF):
    """A BTF whose views come from a Python callable ``fn(i) -> tensor``.

    Used for generated data (the synthetic generator streams views through it
    into a writer) and in tests.
    """

    format = "memory"

    def __init__(self, fn, view_dirs: Directions, light_dirs: Directions,
                 width: int, height: int, *, name: str = "memory",
                 cosine_included: bool = True, meta: dict | None = None):
        super().__init__(path=None, name=name, width=width, height=height,
                         view_dirs=view_dirs, light_dirs=light_dirs,
                         cosine_included=cosine_included, meta=meta)
        self._fn = fn

    def _read_view(self, i):
        return self._fn(i)


class TensorBTF(FunctionBTF):
    """A small BTF held as a list of view tensors (tests, tiny data)."""

    def __init__(self, views, view_dirs: Directions, light_dirs: Directions, **kw):
        views = list(views)
        if len(views) != len(view_dirs):
            raise BTFError(None, f"{len(views)} view tensors for {len(view_dirs)} view directions")
        if not views:
            raise BTFError(None, "no views")
        nl, h, w, c = views[0].shape
        super().__init__(lambda i: views[i], view_dirs, light_dirs, w, h, **kw)
