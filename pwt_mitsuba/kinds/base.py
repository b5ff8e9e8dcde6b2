"""The shared part of the ``.pwt`` kinds: the :class:`Kind` base class, the
closed-form light bases, the opponent colour matrix and the LZMA2 settings.

See :mod:`pwt_mitsuba.kinds` for what a kind implements.
"""

from __future__ import annotations

import lzma
import math

import drjit as dr

from .. import compute as C
from ..errors import BTFError

#: tabulated light functions are stored as int16 = round(value * PCA_SCALE)
PCA_SCALE = 32767.0

#: orthonormal opponent colour transform (rows: luminance, red-blue, green-magenta)
OPPONENT = ((1 / math.sqrt(3), 1 / math.sqrt(3), 1 / math.sqrt(3)),
            (1 / math.sqrt(2), 0.0, -1 / math.sqrt(2)),
            (1 / math.sqrt(6), -2 / math.sqrt(6), 1 / math.sqrt(6)))

#: the LZMA2 raw stream settings of ``pwt`` view blocks
LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 6, "lc": 0, "lp": 0, "pb": 0}]


# -- closed-form light bases ------------------------------------------------------
def n_monomials(degree: int) -> int:
    """Number of bivariate monomials of total degree <= ``degree``."""
    return (degree + 1) * (degree + 2) // 2 if degree >= 0 else 0


def monomial_exponents(degree: int) -> list:
    """Graded order of monomials u**i v**j: degree 0, then 1 (u, v), 2 (u2, uv, v2) ..."""
    return [(d - j, j) for d in range(degree + 1) for j in range(d + 1)]


def monomial_rows(dirs, degree: int) -> list:
    """Design matrix (list of rows) of graded monomials in paraboloid (u, v)."""
    ex = monomial_exponents(degree)
    return [[u ** i * v ** j for i, j in ex] for u, v in dirs.paraboloid()]


def ptm_rows(dirs) -> list:
    """Malzbender's PTM design matrix: (lu^2, lv^2, lu lv, lu, lv, 1) with (lu, lv) = (x, y)."""
    return [[x * x, y * y, x * y, x, y, 1.0] for x, y, _ in dirs.xyz()]


def _u8(blob, offset, count=-1):
    """``count`` bytes of ``blob`` from ``offset`` as a compute-backend Float array."""
    import numpy as np
    return C.Float(np.frombuffer(blob, dtype=np.uint8, offset=offset, count=count)
                   .astype(np.float32))


def _all_finite(x) -> bool:
    """Every value of the backend array ``x`` finite (one reduction)."""
    r = dr.all(dr.isfinite(x), axis=None)
    return bool(r[0] if hasattr(r, "__len__") else r)


class Kind:
    """Base of the kinds: what they share (see the module doc for the methods).

    An instance belongs to one file: :meth:`parse` keeps that file's
    kind-specific header fields.  The defaults are those of a kind whose
    views are fixed-size blocks with a closed-form (PTM-style) light basis.
    """

    #: the header's ``kind``
    name = ""
    #: planes stored by the renderer even when they are zero in every view
    always_stored = ()
    #: the wavelet of the renderer's mip pyramid (a partial reconstruction for ``pwt``)
    render_wavelet = "haar"
    #: ``filter_type`` stochastic: groups of accumulators that :meth:`texel_value`
    #: multiplies together (``None``: the value is linear in the planes); each group
    #: then reads its own randomly chosen texel, so the expectation of the product
    #: is the product of the bilinear values
    stochastic_groups = None

    def __init__(self, path=None, version: int = 2, n_lights: int = 0, width: int = 1,
                 height: int = 1):
        self.path, self.version = path, version
        self.n_lights, self.width, self.height = n_lights, width, height

    # -- file side -------------------------------------------------------------
    def parse(self, h: dict) -> None:
        """Check and keep the kind-specific fields of header ``h``."""
        self.fixed_size = self.block_size()

    def block_size(self) -> int:
        """Bytes of every view block (fixed-size kinds)."""
        raise NotImplementedError

    def check_block(self, i: int, blob: bytes) -> bytes:
        """The payload of view ``i``'s stored block (its size checked)."""
        if len(blob) != self.fixed_size:
            raise BTFError(self.path, f"view {i} block holds {len(blob)} bytes, expected "
                                      f"{self.fixed_size}")
        return blob

    def poly_rows(self, dirs) -> list:
        """The closed-form light basis at ``dirs``: host rows."""
        return ptm_rows(dirs)

    def light_rows(self, f, dirs, view, tables) -> list:
        """Rows of :meth:`~pwt_mitsuba.pwtfile.PWTBTF.light_matrix`."""
        return f._poly_rows(dirs)

    def eval_view(self, f, i: int, blob: bytes, lights):
        raise NotImplementedError

    def plane_layout(self) -> dict:
        """``kind``, ``n_basis``, ``n_colour`` and ``n_planes`` (see :mod:`planes`)."""
        nb, nc = self.n_basis_planes()
        return {"kind": self.name, "n_basis": nb, "n_colour": nc, "n_planes": nb * nc}

    def n_basis_planes(self) -> tuple:
        """(light basis functions, colour channels per basis function)."""
        raise NotImplementedError

    def view_planes(self, f, i: int):
        raise NotImplementedError

    def tabulated_functions(self, f, i: int) -> tuple:
        """``(K, values flat [light][K])``; none here."""
        return 0, []

    def summary_fields(self, version: int) -> dict:
        return {}

    # -- render side -------------------------------------------------------------
    def check_render(self, path) -> None:
        """Refuse header data that a render cannot use (nothing here)."""

    def nonzero_planes(self, f, i: int) -> list:
        """Planes of view ``i`` with a non-zero value (decodes the planes)."""
        t = self.view_planes(f, i)
        if not _all_finite(t.array):
            raise BTFError(f.path, f"view {i}: the coefficient planes have "
                                   "non-finite (NaN/Inf) values")
        n_planes = self.plane_layout()["n_planes"]
        hw = self.width * self.height
        m = dr.max(dr.abs(C.TensorXf(t.array, shape=(n_planes, hw))), axis=1)
        return [k for k, x in enumerate(m.array) if float(x) > 0.0]

    def render_basis(self, u, v) -> list:
        """The light basis at clamped paraboloid light coordinates (u, v)."""
        raise NotImplementedError

    def plane_factors(self, plane_ids, b) -> list:
        """Per stored plane: (accumulator, light-basis factor); accumulators are the
        file's colour channels."""
        nc = self.plane_layout()["n_colour"]
        return [(k % nc, b[k // nc]) for k in plane_ids]

    def texel_value(self, views, b, accumulate, tabulated):
        """The value from the 3 views ``((view, weight), ...)``, linear in the planes:
        the views sum into the same 3 accumulators.

        ``accumulate(acc, view, weight, basis)`` adds one view's bilinear lookup of
        every stored plane, weighted by ``basis``; ``tabulated(view)`` (or ``None``
        when the file has none) the view's tabulated functions at the light.
        """
        import mitsuba as mi
        acc = [mi.Float(0.0) for _ in range(3)]
        for vi, wv in views:
            bv = b + tabulated(vi) if tabulated is not None else b
            accumulate(acc, vi, wv, bv)
        acc = self.to_rgb(acc)
        return mi.Color3f(acc[0], acc[1], acc[2])

    def to_rgb(self, acc) -> list:
        """The accumulated colour channels in linear RGB."""
        return acc
