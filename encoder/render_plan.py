"""The render store of an encoded file: which rank of principal planes the ``pwt`` BSDF keeps.

What the renderer holds is part of the rate-distortion budget: the ``pwt`` BSDF
renders from ``k`` 8-bit principal planes per view (:mod:`pwt_mitsuba.principal`),
``k`` bytes per texel and mip texel plus a small table, so the encoder chooses ``k``
for the file it wrote, by the same solve the plugin runs at load:

* the truncation energy of every rank (``trace(H) - sum_j<k u_j^T H u_j``, summed
  over views) and the 8-bit rounding energy of its planes (level 0) are measured
  against the file's own values at the measured lights;
* the store's error against the source is estimated as the file's plus these two
  (the truncation is orthogonal to the file's values, the rounding nearly so), and
  the smallest rank within :data:`RENDER_TOLERANCE` x the file's RMSE is taken, among
  the ranks whose store (every mip level) fits the render budget (bytes per texel
  and view, default :data:`RENDER_BUDGET`, below PTM-RGB's 18); when none is within
  the tolerance, the largest that fits.

A file at a low budget has a large error of its own, so a small rank suffices: the
render store shrinks with the file.  The choice is written in the header's
``render`` field (``{"store": "principal", "rank": k, "version": 1}``); where the file has
room for it (:func:`rotation_reserve`, :data:`ROTATION_SHARE`), with the chosen subspace
(version 2, ``rotation``: :func:`pwt_mitsuba.principal.rotation_columns`), which lets
the plugin build the store in one read of each view.  The rank is then chosen from that
subspace's energies, measured with its columns as the file rounds them.

Example
-------
>>> from encoder.render_plan import render_bytes_per_texel_view
>>> round(render_bytes_per_texel_view(8, n_lights=151, height=400, width=400, levels=5), 2)
10.72
"""

from __future__ import annotations

import math
import os
import tempfile

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import principal as PR
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.plugins.mipmaps import max_levels
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.pwtfile import header_bytes, open_pwt, write_pwt

__all__ = ["RENDER_BUDGET", "RENDER_TOLERANCE", "ROTATION_SHARE", "plan_render",
           "render_bytes_per_texel_view", "rotation_reserve", "rounding_energy"]

#: the default render budget: bytes per texel and view of the store, every mip level
#: and the table included (PTM-RGB's file is 18)
RENDER_BUDGET = 16.0
#: the rank is the smallest whose estimated RMSE is within this factor of the file's
RENDER_TOLERANCE = 1.05
#: a file without a size target stores its principal subspace (the plugin then reads each
#: view once) while it takes at most this share of the file; a size target reserves
#: the default rank's bound when that is within this share of the budget
#: (:func:`rotation_reserve`)
ROTATION_SHARE = 0.01


def render_bytes_per_texel_view(k: int, n_lights: int, height: int, width: int,
                                levels: int) -> float:
    """Bytes per texel and view of a rank-``k`` store (:func:`pwt_mitsuba.principal.store_bytes`)."""
    return PR.store_bytes(k, 1, n_lights, height, width, levels) / (height * width)


def rotation_reserve(n_views: int, n_planes: int, budget) -> int:
    """Bytes a size target of ``budget`` bytes keeps for the principal subspace in the
    header: the default rank's columns over every plane (float16; zero rows compress, so
    the field takes less), or 0 when that is more than :data:`ROTATION_SHARE` of the
    budget (small files: their load is fast without it)."""
    need = PR.rotation_bytes(n_views, n_planes, PR.DEFAULT_RANK)
    return need if budget is not None and need <= ROTATION_SHARE * budget else 0


def rounding_energy(P) -> list:
    """``[V][k]``: the squared error of rounding each principal plane ``P`` ``[V, k, hw]``
    to 8 bits over its own range (level 0)."""
    V, k, hw = P.shape
    lo = dr.block_reduce(dr.ReduceOp.Min, P.array, hw)
    hi = dr.block_reduce(dr.ReduceOp.Max, P.array, hw)
    s = hi - lo
    j = dr.arange(C.UInt32, V * k * hw) // hw
    sj, lj = dr.gather(C.Float, s, j), dr.gather(C.Float, lo, j)
    q = dr.round((P.array - lj) / dr.select(sj > 0, sj, 1.0) * PR.UNORM)
    err = P.array - (lj + sj * q / PR.UNORM)
    e = C.block_sum(C.Float64(err * err), hw)          # bits independent of the threads
    return C.to_numpy(e, "float64").reshape(V, k).tolist()


def _measure(f, progress, fmt=None) -> dict:
    """Truncation and rounding energies per rank over every view of file ``f``: of the
    subspace the plugin solves at load (``solved``) and, with a rotation format ``fmt``
    (:func:`pwt_mitsuba.principal.rotation_format`), of the one the file would store
    (``stored``: the exact Gram's, its columns rounded as ``fmt`` keeps them;
    ``columns`` ``[V, p, max rank]``)."""
    kind = f.kind
    rotation = fmt is not None
    n_planes = kind.plane_layout()["n_planes"]
    plane_ids = list(range(n_planes))          # as the plugin solves (pwt_bsdf._load)
    kmax = max(PR.RANKS)
    sums = {name: {"residual": {k: 0.0 for k in PR.RANKS},
                   "rounding": {k: 0.0 for k in PR.RANKS}}
            for name in (("solved", "stored") if rotation else ("solved",))}
    total = 0.0
    cols = []
    hw = f.width * f.height
    bar = Progress(f.n_views, "render store: views", enabled=progress)

    def add(name, pr, X):
        e = rounding_energy(PR.planes(pr, X, kmax))
        for k in PR.RANKS:
            sums[name]["residual"][k] += pr.residual(k)
            sums[name]["rounding"][k] += math.fsum(x for row in e for x in row[:k])

    for v0, v1 in PR.chunks_of(f.n_views, len(plane_ids) * hw * 4):
        views = list(range(v0, v1))
        chunk = PR.read_chunk(kind, views, plane_ids, f.path)
        X = chunk.X if chunk.wavelet is None else PR.synthesise(*chunk.packets)
        G = PR.gram(X)
        # the plugin's load-time subspace (from the packets' Gram), measured exactly
        pr = chunk.solve(G_eval=G)
        total += sum(pr.total)
        add("solved", pr, X)
        if rotation:
            # the exact Gram's subspace, as the file's columns give it to the plugin
            means, texels = chunk.means()
            exact = PR.solve_gram(G, chunk.A, means=means, texels=texels)
            W = PR.rotation_rounded(PR.rotation_columns(exact, G, means, texels, kmax),
                                    (v1 - v0, len(plane_ids), kmax), fmt)
            cols.append(W.array)
            add("stored", PR.solve_rotation(chunk.A, W, means, texels, G=G), X)
        del chunk, X, G
        bar(len(views))
    out = {"energy": total, "planes": len(plane_ids), **sums}
    if rotation:
        out["columns"] = C.TensorXf64(dr.concat(cols) if len(cols) > 1 else cols[0],
                                      shape=(f.n_views, len(plane_ids), kmax))
    return out


def plan_render(header: dict, blocks, file_sse: float, *, budget=None,
                tolerance=RENDER_TOLERANCE, path=None, progress=False,
                size_budget=None) -> dict:
    """Choose the render rank of the file ``header`` + ``blocks`` (written to a temporary
    file and read back, as the plugin will), whose squared error against its source is
    ``file_sse``.  Returns the report: ``rank``, ``estimated_rmse_ratio``,
    ``within_tolerance``, ``bytes`` / ``bytes_per_texel_view`` of the store, the
    budget, per rank the energies, bytes and estimated ratio, and ``rotation`` (the
    field's data, or ``None``) with ``rotation_note``.

    ``budget`` (bytes per texel and view): a budget no rank fits is refused
    (:class:`BTFError` naming ``path``).  ``None`` is the default budget,
    :data:`RENDER_BUDGET`, as an aim: a file so small that even the smallest store
    passes it (its per-light table weighs on few texels) gets the smallest rank, and
    the report says so (``over_default_budget``).

    The chosen subspace goes in the header (the report's ``rotation``; the plugin then
    reads each view once, :func:`pwt_mitsuba.principal.solve_rotation`) when it fits: within
    ``size_budget`` (the file's size target, bytes) or, without one, within
    :data:`ROTATION_SHARE` of the file; the rank is then chosen from that subspace's
    energies (the exact Gram's: a little less truncation than the load-time solve's),
    else from the load-time solve's."""
    soft = budget is None
    if soft:
        budget = RENDER_BUDGET
    if not (isinstance(budget, (int, float)) and not isinstance(budget, bool)
            and math.isfinite(budget) and budget > 0):
        raise BTFError(path, f"the render budget must be a positive number of bytes per "
                             f"texel and view, not {budget!r}")
    w, h = int(header["width"]), int(header["height"])
    n_views, n_lights = len(header["view_dirs"]["theta"]), len(header["light_dirs"]["theta"])
    levels = max_levels(h, w)

    def bpt(k):
        return render_bytes_per_texel_view(k, n_lights, h, w, levels)

    smallest = min(PR.RANKS)
    over = soft and bpt(smallest) > budget
    if over:
        budget = bpt(smallest)
    if bpt(smallest) > budget:
        raise BTFError(path, f"the render budget of {budget:g} B per texel and view is below "
                             f"the smallest render store (rank {smallest}: {bpt(smallest):.2f} "
                             f"B per texel and view with every mip level)")
    fd, tmp = tempfile.mkstemp(suffix=".pwt", prefix="pwt-render-plan-")
    os.close(fd)
    try:
        size = write_pwt(tmp, header, blocks)
        with open_pwt(tmp) as f:
            if not PR.is_linear(f.kind):
                return {"store": "coefficients"}
            n_planes = f.kind.plane_layout()["n_planes"]
            fmt = PR.rotation_format(f.kind.codec)
            room = (size_budget - size if size_budget is not None
                    else ROTATION_SHARE * size)
            # worth measuring when the smallest rank's columns may fit
            want = PR.rotation_bytes(n_views, n_planes, smallest) <= max(room, 0)
            m = _measure(f, progress, fmt if want else None)
    finally:
        os.unlink(tmp)
    field, note, used = None, "not stored: the file is too small for it", m["solved"]
    choice = _choose(used, file_sse, budget, bpt, tolerance)
    if want:
        stored = _choose(m["stored"], file_sse, budget, bpt, tolerance)
        k = stored[0]
        data = PR.encode_rotation(PR.first_columns(m["columns"], k).array, n_views,
                                   n_planes, k, fmt)
        grow = (len(header_bytes({**header, "render": PR.render_field(k, data)}))
                - len(header_bytes({**header, "render": PR.render_field(k)})))
        if grow <= room:
            field, used, choice = data, m["stored"], stored
            note = f"stored: {grow} bytes, {k} columns"
        else:
            note = (f"not stored: {grow} bytes at rank {k}, more than the {max(int(room), 0)} "
                    f"bytes " + ("left in the size budget" if size_budget is not None
                                 else f"of {100 * ROTATION_SHARE:g} % of the file"))
    k, ratio, ok = choice
    ranks = {str(r): {"residual": used["residual"][r], "rounding": used["rounding"][r],
                      "bytes_per_texel_view": bpt(r),
                      "estimated_rmse_ratio": math.sqrt((file_sse + used["residual"][r]
                                                         + used["rounding"][r])
                                                        / max(file_sse, 1e-300))}
             for r in PR.RANKS}
    nbytes = PR.store_bytes(k, n_views, n_lights, h, w, levels)
    return {"store": "principal", "rank": k, "estimated_rmse_ratio": ratio,
            "within_tolerance": ok, "tolerance": tolerance,
            "budget_bytes_per_texel_view": RENDER_BUDGET if over else budget,
            "over_default_budget": over,
            "bytes": nbytes, "bytes_per_texel_view": nbytes / (n_views * h * w),
            "mip_levels": levels, "planes": m["planes"], "energy": m["energy"], "ranks": ranks,
            "rotation": field, "rotation_note": note}


def _choose(energies, file_sse, budget, bpt, tolerance):
    """:func:`pwt_mitsuba.principal.choose_rank` on ``energies`` (``residual`` and
    ``rounding`` per rank)."""
    return PR.choose_rank(file_sse, energies["residual"].__getitem__,
                          energies["rounding"].__getitem__, budget, bpt, tolerance)
