"""The shared part of the ``.pwt`` kinds: the :class:`Kind` base class, the fields
every kind's header has (:func:`base_header`) and the closed-form light bases.

See :mod:`pwt_mitsuba.kinds` for what a kind implements.
"""

from __future__ import annotations

import math

import drjit as dr

from .. import compute as C
from ..errors import BTFError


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


# -- writing ------------------------------------------------------------------------
def base_header(kind, name, width, height, view_dirs, light_dirs, cosine_included, meta,
                sampling=None, render=None) -> dict:
    """The header fields of every kind (``docs/format.md``); ``sampling`` is the
    :class:`~pwt_mitsuba.sampling.SamplingTable` of the raw data, or None; ``render`` the
    header's ``render`` field (the render store's rank), or None."""
    h = {"kind": kind, "name": name, "width": int(width), "height": int(height),
         "channels": 3, "view_dirs": view_dirs.to_json(), "light_dirs": light_dirs.to_json(),
         "cosine_included": bool(cosine_included), "meta": dict(meta or {})}
    if sampling is not None:
        h["sampling"] = sampling.to_json()
    if render is not None:
        h["render"] = dict(render)
    return h


# -- reading ------------------------------------------------------------------------
def _u8(blob, offset, count=-1):
    """``count`` bytes of ``blob`` from ``offset`` as a compute-backend Float array."""
    import numpy as np
    return C.Float(np.frombuffer(blob, dtype=np.uint8, offset=offset, count=count)
                   .astype(np.float32))


class Kind:
    """Base of the kinds: what they share (see the module doc for the methods).

    An instance belongs to one file: ``path``, format ``version``, the measured
    ``light_dirs``, the texel size and ``blocks`` (view -> its stored, CRC-checked
    bytes; the container's) are the file's, and :meth:`parse` keeps its
    kind-specific header fields.  The defaults are those of a kind whose views
    are fixed-size blocks with a closed-form (PTM-style) light basis.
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
    #: the values :meth:`view_bands` gives are finite by construction (the header's
    #: checks bound them), so a reader need not check each view's
    finite_bands = False

    def __init__(self, path=None, version: int = 2, light_dirs=None, width: int = 1,
                 height: int = 1, blocks=None):
        self.path, self.version = path, version
        self.light_dirs = light_dirs
        self.n_lights = 0 if light_dirs is None else len(light_dirs)
        self.width, self.height = width, height
        self._blocks = blocks
        self._last = None           # (view, payload) of the last payload read
        self._rows_cache = {}
        self._dmap = None

    def __repr__(self):
        return f"<{type(self).__name__} {self.name!r}>"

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

    def payload(self, i: int) -> bytes:
        """View ``i``'s payload (:meth:`check_block` of its stored block); the last one
        is kept, since the tables, functions and planes of a view are usually read one
        after another."""
        if self._last is not None and self._last[0] == i:
            return self._last[1]
        blob = self.check_block(i, self._blocks(i))
        self._last = (i, blob)
        return blob

    def poly_rows(self, dirs) -> list:
        """The closed-form light basis at ``dirs``: host rows."""
        return ptm_rows(dirs)

    def _poly_rows(self, dirs) -> list:
        """:meth:`poly_rows`, cached per direction set."""
        key = (dirs.theta, dirs.phi)
        rows = self._rows_cache.get(key)
        if rows is None:
            rows = self.poly_rows(dirs)
            if len(self._rows_cache) > 8:
                self._rows_cache.clear()
            self._rows_cache[key] = rows
        return rows

    def light_map(self):
        """The :class:`~pwt_mitsuba.dirmap.DirectionMap` of the measured lights (cached)."""
        if self._dmap is None:
            from ..dirmap import DirectionMap
            self._dmap = DirectionMap(self.light_dirs)
        return self._dmap

    def _interp_rows(self, lights):
        """Barycentric weights of ``lights`` over the measured ones: list of (idx, w)."""
        if lights.same_as(self.light_dirs):
            return [((j, j, j), (1.0, 0.0, 0.0)) for j in range(self.n_lights)]
        return self.light_map().weights(lights.paraboloid())

    def _table_rows(self, dirs, k: int, funcs, width: int) -> list:
        """Tabulated functions (flat [k][light]) interpolated at ``dirs``, padded to ``width``."""
        nl = self.n_lights
        return [[math.fsum(wj * funcs[t * nl + j] for j, wj in zip(idx, w)) if t < k else 0.0
                 for t in range(width)] for idx, w in self._interp_rows(dirs)]

    def light_rows(self, dirs, view=None, tables=None) -> list:
        """Rows of :meth:`light_matrix` (host lists)."""
        return self._poly_rows(dirs)

    def light_matrix(self, dirs, view=None, tables=None):
        """[n_dirs, n_basis] tensor: the stored light basis evaluated at ``dirs``
        (:meth:`light_rows`)."""
        rows = self.light_rows(dirs, view, tables)
        return C.tensor([x for r in rows for x in r], (len(dirs), len(rows[0])))

    def eval_view(self, i: int, blob: bytes, lights):
        """View ``i`` (payload ``blob``) at ``lights``: tensor ``[n, H, W, 3]`` RGB."""
        raise NotImplementedError

    def light_factors(self, i: int):
        """``[n_lights, n_basis]`` tensor: each light basis function of view ``i`` at each
        measured light, so that the view's value at light ``l``, texel ``t`` is
        ``to_rgb(sum_k F[l, k] * plane[k * n_colour + c][t])`` (linear kinds, see
        :attr:`stochastic_groups`; what :mod:`pwt_mitsuba.principal` factors)."""
        return self.light_matrix(self.light_dirs, i)

    def plane_layout(self) -> dict:
        """``kind``, ``n_basis``, ``n_colour`` and ``n_planes`` (see :mod:`planes`)."""
        nb, nc = self.n_basis_planes()
        return {"kind": self.name, "n_basis": nb, "n_colour": nc, "n_planes": nb * nc}

    def n_basis_planes(self) -> tuple:
        """(light basis functions, colour channels per basis function)."""
        raise NotImplementedError

    def view_planes(self, i: int):
        """The coefficient planes of view ``i``: tensor ``[n_planes, H, W]``."""
        raise NotImplementedError

    def view_packets(self, i: int):
        """View ``i``'s planes as wavelet packets, when the kind stores them so:
        ``(coefficients [n_planes, 4**depth, H >> depth, W >> depth, 1], wavelet, held)``
        with ``wavelets.wp_reconstruct(coefficients, wavelet)`` equal to
        :meth:`view_planes` and ``held`` the bands ``plane * 4**depth + subband`` the view
        stores (every other band is zero);
        ``None`` for kinds that store the planes themselves (here).  Linear in the
        planes, so a linear map of the planes can be applied before the synthesis
        (:mod:`pwt_mitsuba.principal`)."""
        return None

    def tabulated_functions(self, i: int) -> tuple:
        """``(K, values flat [light][K])``; none here."""
        return 0, []

    def summary_fields(self) -> dict:
        return {}

    # -- render side -------------------------------------------------------------
    def check_render(self, path) -> None:
        """Refuse header data that a render cannot use (nothing here)."""

    def nonzero_planes(self, i: int) -> list:
        """Planes of view ``i`` with a non-zero value (decodes the planes)."""
        t = self.view_planes(i)
        if not C.all_finite(t):
            raise BTFError(self.path, f"view {i}: the coefficient planes have "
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
