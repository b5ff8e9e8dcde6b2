"""The light-sampling table of a BTF: where its reflectance is, per view.

``sampling="btf"`` (both BSDFs) draws light directions from the captured
reflectance itself.  What it samples is computed here, once, by one function
for every source -- the encoder (from the raw input, stored in the ``.pwt``)
and the ``btf`` BSDF (from the same file) -- so the ground truth and its
compression sample the same directions for the same lookup:

* :func:`texel_subset` -- a fixed regular grid of at most ``SUBSET_SIDE`` x
  ``SUBSET_SIDE`` texels of the image;
* :func:`luminance_row` -- per measured light of one view, the mean luminance
  (Rec. 709 weights of linear sRGB) of those texels, clamped at 0, divided by
  the light's cos(theta) when the data includes it (:func:`light_divisors`: a
  BRDF-like ratio, constant for a Lambertian material, so the coarse scale below
  costs a diffuse capture nothing), relative to the view's largest, on a
  logarithmic scale of 6 bits: ``q = round(63 + 4
  log2(mean / largest))`` clamped to [0, 63], 0 meaning zero (so 63 is the
  largest, one step is a factor 2^(1/4), 19 %, and the range reaches 2^-15.75;
  a density off by at most half a step costs about 1 % of variance, and 6 bits
  halve the table's bytes against 8).
  :class:`SamplingTable` holds ``n_views x n_lights`` of them; integers are
  what the ``.pwt`` header stores (``sampling.q``), so the table survives the
  file bit for bit;
* :func:`light_table` -- the table of a whole :class:`~pwt_mitsuba.btf.BTF`,
  one view at a time (:meth:`~pwt_mitsuba.btf.BTF.texels` reads only the
  subset; a UBO2014 file forms it from its factors);
* :meth:`SamplingTable.grid` -- per view the density the BSDFs sample: the
  table interpolated over the lights exactly as a lookup interpolates the BTF
  (barycentric over the Delaunay triangulation in paraboloid coordinates,
  pulled onto the measured hull, the cosine factor beyond it), at the cell
  centres of a ``GRID_RES`` x ``GRID_RES`` grid over the unit square that
  Mitsuba's ``square_to_cosine_hemisphere`` maps onto the hemisphere, divided by
  the cell's cos(theta): a density p over the square is the density p cos(theta)
  / pi over solid angle, so a Lambertian BTF (value proportional to the cosine)
  gives a constant grid, i.e. exactly cosine-weighted sampling, and a lobe gives
  its shape;
* :meth:`SamplingTable.distribution` -- those grids as piecewise-constant
  distributions (density, row and cell cumulative distributions), which
  :class:`pwt_mitsuba.plugins.lightsampler.LightSampler` samples and evaluates.

The table is texel averaged: it follows the lobe's direction and width, not
per-texel changes of it.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 4, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((5, 2, 3, 3), 0.5), d, d, 3, 2)
>>> t = light_table(b, progress=False)
>>> t.n_views, t.n_lights, t.row(0)   # 0.5 at every light: over cos(45 deg) it is larger
(5, 5, [61, 63, 63, 63, 63])
>>> lam = FunctionBTF(lambda i: C.TensorXf(C.Float([0.5] * 18 + [0.5 * 0.5 ** 0.5] * 72),
...                                        shape=(5, 2, 3, 3)), d, d, 3, 2)
>>> light_table(lam, progress=False).row(0)   # a Lambertian: the value follows the cosine
[63, 63, 63, 63, 63]
"""

from __future__ import annotations

import math

import drjit as dr

from . import compute as C
from .btf import gather_texels
from .errors import BTFError
from .progress import Progress

__all__ = ["SUBSET_SIDE", "GRID_RES", "Q_MAX", "Q_STEPS", "DEFINITION", "LUMINANCE", "SamplingTable", "texel_subset",
           "gather_texels", "light_divisors", "luminance_row", "light_table", "light_rows", "cell_directions",
           "view_row"]

#: the texel subset is a regular grid of at most this many texels per side
SUBSET_SIDE = 32
#: nodes per side of the sampling grid over the unit square
GRID_RES = 64
#: the smallest cos(theta_light) a table entry is divided by
MIN_COS = 0.05
#: a view's largest table entry (6-bit logarithmic scale)
Q_MAX = 63
#: table steps per octave
Q_STEPS = 4
#: luminance of linear sRGB (Rec. 709)
LUMINANCE = (0.2126, 0.7152, 0.0722)
#: the header's ``sampling.definition``: names the computation in the module doc (mean
#: Rec. 709 luminance of :func:`texel_subset`'s texels, clamped at 0, over the light's
#: cos(theta) when the data includes it (:func:`light_divisors`), 6-bit log scale of
#: 4 steps per octave below the view's largest); checked on reading
DEFINITION = "mean-luminance-over-cos-32x32-log6-v1"


def texel_subset(height: int, width: int, side: int = SUBSET_SIDE) -> list:
    """Flat texel indices ``y * width + x`` of a regular grid of at most ``side`` x
    ``side`` texels (the centres of equal bands of rows and columns).

    >>> texel_subset(4, 6, side=2)
    [7, 10, 19, 22]
    """
    ny, nx = min(int(height), side), min(int(width), side)
    ys = [((2 * j + 1) * height) // (2 * ny) for j in range(ny)]
    xs = [((2 * i + 1) * width) // (2 * nx) for i in range(nx)]
    return [y * width + x for y in ys for x in xs]


def light_divisors(lights, cosine_included: bool) -> list:
    """What a light's mean luminance is divided by in the table: cos(theta_light) (at least
    :data:`MIN_COS`) for data that includes it, else 1."""
    if not cosine_included:
        return [1.0] * len(lights)
    return [max(math.cos(math.radians(t)), MIN_COS) for t in lights.theta]


def luminance_row(texels, divisors=None) -> list:
    """One view's table row from its subset texels ``[n_lights, S, 3]`` (see module doc);
    ``divisors``: per light (:func:`light_divisors`; default 1)."""
    nl, s, _ = texels.shape
    a = texels.array
    lane = dr.arange(C.UInt32, nl * s) * 3
    y = (LUMINANCE[0] * dr.gather(C.Float, a, lane) + LUMINANCE[1] * dr.gather(C.Float, a, lane + 1)
         + LUMINANCE[2] * dr.gather(C.Float, a, lane + 2))
    mean = dr.maximum(C.block_sum(y, s) * (1.0 / s), 0.0)      # (bits: data only)
    if divisors is not None:
        mean = mean / C.Float(divisors)
    dr.eval(mean)
    top = float(dr.max(mean)[0]) if nl else 0.0
    if not math.isfinite(top):
        raise ValueError("non-finite values")
    if top <= 0.0:
        return [0] * nl
    rel = dr.log2(dr.maximum(mean * (1.0 / top), 1e-30))
    q = C.UInt32(dr.clip(dr.round(Q_MAX + Q_STEPS * rel), 0.0, float(Q_MAX)))
    return [int(x) for x in q]


class SamplingTable:
    """``n_views x n_lights`` integers: where each view's reflectance is (module doc)."""

    def __init__(self, q: list, n_views: int, n_lights: int, path=None):
        if len(q) != n_views * n_lights:
            raise BTFError(path, f"sampling table has {len(q)} entries, expected "
                                 f"{n_views} views x {n_lights} lights")
        self.q = [int(x) for x in q]
        self.n_views, self.n_lights = int(n_views), int(n_lights)

    def row(self, view: int) -> list:
        return self.q[view * self.n_lights:(view + 1) * self.n_lights]

    # -- the .pwt header field ---------------------------------------------------
    def to_json(self) -> dict:
        """The ``sampling`` field of a ``.pwt`` header."""
        return {"definition": DEFINITION, "q": list(self.q)}

    @classmethod
    def from_json(cls, path, obj, n_views: int, n_lights: int) -> "SamplingTable":
        """The header's ``sampling`` field, checked (:class:`BTFError` naming ``path``)."""
        if not isinstance(obj, dict) or not isinstance(obj.get("q"), list):
            raise BTFError(path, "header field sampling must be an object with a list q")
        if obj.get("definition") != DEFINITION:
            raise BTFError(path, "header field sampling has an unknown definition (written by "
                                 "another version?); re-encode the file")
        q = obj["q"]
        if len(q) != n_views * n_lights:
            raise BTFError(path, f"sampling table has {len(q)} entries, expected "
                                 f"{n_views} views x {n_lights} lights")
        if not all(type(x) is int and 0 <= x <= Q_MAX for x in q):
            raise BTFError(path, f"sampling table entries must be integers in [0, {Q_MAX}]")
        return cls(q, n_views, n_lights, path)

    # -- the density the BSDFs sample ----------------------------------------------
    def grid(self, light_map, cosine_included: bool, res: int = GRID_RES):
        """Per view the table interpolated at the sampling grid's cell centres and
        divided by their cos(theta) (module doc): a compute tensor ``[n_views, res,
        res]`` (row j = t, column i = s), every value > 0.

        ``light_map`` is the :class:`~pwt_mitsuba.dirmap.DirectionMap` of the lights
        (the lookups' map).  A floor of 1e-6 of a view's largest value keeps every
        cell reachable and every view's integral positive.
        """
        cells, factor = cell_directions(light_map, cosine_included, res)
        # a table entry is a light's value over its divisor: the value a lookup
        # interpolates is entry x divisor (light_divisors)
        div = light_divisors(light_map.dirs, cosine_included)
        g = res * res
        idx, wts = [], []
        for k in range(3):
            idx.append(C.UInt32([n[0][k] for n in cells]))
            wts.append(C.Float([n[1][k] * div[n[0][k]] * f                   # / cos
                                for n, f in zip(cells, factor)]))
        qi = C.Float(self.q)
        q = dr.select(qi > 0, dr.exp2((qi - Q_MAX) * (1.0 / Q_STEPS)), 0.0)
        lane = dr.arange(C.UInt32, self.n_views * g)
        view, cell = lane // g, lane % g
        val = C.Float(0.0)
        for k in range(3):
            li = dr.gather(C.UInt32, idx[k], cell)
            val += dr.gather(C.Float, wts[k], cell) * dr.gather(C.Float, q, view * self.n_lights
                                                                + li)
        top = dr.block_reduce(dr.ReduceOp.Max, val, g)
        floor = dr.gather(C.Float, top, view) * 1e-6 + 1e-20
        val = dr.maximum(val, 0.0) + floor
        dr.eval(val)
        return C.TensorXf(val, shape=(self.n_views, res, res))

    def distribution(self, light_map, cosine_included: bool, res: int = GRID_RES) -> dict:
        """The piecewise-constant distributions the BSDFs sample, per view over the unit
        square's ``res x res`` cells (:meth:`grid`'s values), as flat compute arrays:

        * ``pdf`` ``[view][j][i]``: the density over the square in cell (i, j) (it
          integrates to 1 per view);
        * ``rows`` ``[view][j]``: the cumulative distribution of the rows (t);
        * ``cols`` ``[view][j][i]``: per row the cumulative distribution of its cells (s);
        * ``res``.

        A sample picks a row by ``rows``, a cell by that row's ``cols`` and a uniform
        point in the cell (:class:`pwt_mitsuba.plugins.lightsampler.LightSampler`).
        """
        grid = self.grid(light_map, cosine_included, res).array
        nv = self.n_views
        rows = dr.arange(C.UInt32, nv * res)                 # (view, j)
        cols = dr.zeros(C.Float, nv * res * res)
        acc = dr.zeros(C.Float, nv * res)
        for i in range(res):                                 # row-wise running sums
            acc = acc + dr.gather(C.Float, grid, rows * res + i)
            dr.scatter(cols, acc, rows * res + i)
        row_sum = acc
        views = dr.arange(C.UInt32, nv)
        marg = dr.zeros(C.Float, nv * res)
        macc = dr.zeros(C.Float, nv)
        for j in range(res):
            macc = macc + dr.gather(C.Float, row_sum, views * res + j)
            dr.scatter(marg, macc, views * res + j)
        dr.eval(cols, marg, row_sum, macc)
        lane = dr.arange(C.UInt32, nv * res * res)
        cols = cols / dr.gather(C.Float, row_sum, lane // res)
        lane_r = dr.arange(C.UInt32, nv * res)
        marg = marg / dr.gather(C.Float, macc, lane_r // res)
        pdf = grid * (res * res) / dr.gather(C.Float, macc, lane // (res * res))
        dr.eval(cols, marg, pdf)
        return {"pdf": pdf, "rows": marg, "cols": cols, "res": res}


def cell_directions(light_map, cosine_included: bool, res: int = GRID_RES):
    """The grid's cell centres as barycentric light corners, and their factors.

    Cell ``(j, i)`` (row j, column i) has its centre at ``(s, t) = ((i + 1/2) / res,
    (j + 1/2) / res)``; its direction is Mitsuba's ``square_to_cosine_hemisphere(s, t)``
    (computed here in the same formulas), its corners and weights those of
    :meth:`~pwt_mitsuba.dirmap.DirectionMap.weights`, and the factor 1 / cos(theta)
    times the one a lookup applies beyond the measured hull (cos(theta) /
    cos(theta_clamped) when the data includes the cosine, else 1).  Returns
    ``(corners, factors)``, one entry per cell in row-major order.
    """
    pts, zs = [], []
    for j in range(res):
        for i in range(res):
            x, y, z = _cosine_hemisphere((i + 0.5) / res, (j + 0.5) / res)
            d = 1.0 + max(z, 0.0)
            pts.append((x / d, y / d))
            zs.append(max(z, 0.0))
    corners = light_map.weights(pts)
    factors = []
    for (u, v), z in zip(pts, zs):
        f = 1.0
        if cosine_included:
            uc, vc, outside = light_map.clamp(u, v)
            if outside:
                r2 = uc * uc + vc * vc
                zc = (1.0 - r2) / (1.0 + r2)
                f = z / max(zc, 1e-6)
        factors.append(f / max(z, 1e-6))
    return corners, factors


def _cosine_hemisphere(s: float, t: float):
    """Mitsuba's ``square_to_cosine_hemisphere`` (concentric disk, projected up)."""
    x, y = 2.0 * s - 1.0, 2.0 * t - 1.0
    if x == 0.0 and y == 0.0:
        r, phi = 0.0, 0.0
    elif abs(x) > abs(y):
        r, phi = x, (math.pi / 4) * (y / x)
    else:
        r, phi = y, math.pi / 2 - (math.pi / 4) * (x / y)
    px, py = r * math.cos(phi), r * math.sin(phi)
    return px, py, math.sqrt(max(1.0 - (px * px + py * py), 0.0))


def light_table(btf, progress: bool = True) -> SamplingTable:
    """The sampling table of ``btf`` (module doc), one view at a time.

    Reads only the texel subset of each view (:meth:`~pwt_mitsuba.btf.BTF.texels`).
    Raises :class:`BTFError` naming the file for non-finite values.
    """
    bar = Progress(btf.n_views, f"sampling table: {btf.name}: views", enabled=progress)
    q = light_rows(btf, range(btf.n_views), bar.update)
    return SamplingTable(q, btf.n_views, btf.n_lights, btf.path)


def light_rows(btf, views, on_view=None) -> list:
    """The table rows of ``views``, one after the other (``n_lights`` integers each), as
    :func:`light_table` measures them (a row depends on its view only: views measured
    apart, e.g. by the workers of a distributed encode, join into the same table);
    ``on_view()`` after each."""
    idx = texel_subset(btf.height, btf.width)
    div = light_divisors(btf.light_dirs, btf.cosine_included)
    q = []
    for i in views:
        q.extend(row_of(btf, i, btf.texels(i, idx), div))
        if on_view is not None:
            on_view()
    return q


def view_row(btf, view: int, tensor) -> list:
    """View ``view``'s table row from its decoded tensor ``[n_lights, H, W, 3]``, for a
    caller that decodes every view anyway (the ``btf`` BSDF's raw store): the texels
    :meth:`~pwt_mitsuba.btf.BTF.texels` reads, so the row :func:`light_table` gives."""
    return row_of(btf, view, gather_texels(tensor, texel_subset(btf.height, btf.width)),
                  light_divisors(btf.light_dirs, btf.cosine_included))


def row_of(btf, view: int, texels, divisors=None) -> list:
    """:func:`luminance_row` of ``texels``, a :class:`BTFError` naming the file and view
    for non-finite values."""
    try:
        return luminance_row(texels, divisors)
    except ValueError:
        raise BTFError(btf.path, f"view {view}: non-finite values in the texels of the "
                                 f"sampling table") from None
