"""BTF-space evaluation of a compressed BTF against its reference (``pwt-eval``).

RMSE and PSNR (peak = max reference value) over all views x lights x texels x
channels in linear units, a per-view table, bytes on disk, compression ratio
vs raw float16 and vs PTM-RGB (18 bytes x texels x views).  Views are compared
one at a time.  :func:`holdout_evaluate` re-encodes the reference without a
fraction of its lights (same settings as a given ``.pwt``) and scores only the
held-out lights (interpolation quality).

Example
-------
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 0.0)))
>>> a = FunctionBTF(lambda i: C.full((5, 2, 2, 3), 0.5), d, d, 2, 2)
>>> b = FunctionBTF(lambda i: C.full((5, 2, 2, 3), 0.4), d, d, 2, 2)
>>> round(evaluate(a, b)["rmse"], 6)
0.1
"""

from __future__ import annotations

import math
import os
import tempfile

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import BTF, FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError

from .ptm import ptm_rgb_bytes

__all__ = ["evaluate", "check_compatible", "holdout_split", "holdout_evaluate",
           "holdout_interpolation_floor",
           "LightSubsetBTF"]


def check_compatible(ref: BTF, cmp: BTF):
    """Refuse (:class:`BTFError`) a ``cmp`` whose image size or view directions differ."""
    if (ref.width, ref.height) != (cmp.width, cmp.height):
        raise BTFError(cmp.path, f"image size {cmp.width} x {cmp.height} differs from the "
                                 f"reference's {ref.width} x {ref.height}")
    if not ref.view_dirs.same_as(cmp.view_dirs):
        raise BTFError(cmp.path, "view directions differ from the reference's")


def evaluate(reference: BTF, compressed: BTF, *, lights: Directions | None = None,
             light_index=None, progress=None) -> dict:
    """Compare ``compressed`` with ``reference`` view by view.

    ``compressed`` is any :class:`BTF`: an open ``.pwt`` (``bytes_on_disk``,
    ``kind``) or a file of another format such as a UBO2014 DFMF (bytes = its
    file size, ``kind`` = its ``format``).

    ``lights``/``light_index`` restrict the score to some reference lights
    (``compressed.eval_view`` evaluates them); by default all lights, and the
    light tables must agree.
    """
    check_compatible(reference, compressed)
    if lights is None and not reference.light_dirs.same_as(compressed.light_dirs):
        raise BTFError(compressed.path, "light directions differ from the reference's")
    sse, peak, per_view = 0.0, 0.0, []
    n_l = reference.n_lights if light_index is None else len(light_index)
    n_view_vals = n_l * reference.width * reference.height * 3
    sel = None if light_index is None else C.UInt32(list(light_index))
    blk = reference.width * reference.height * 3
    for i in range(reference.n_views):
        r = reference.view(i).array
        if sel is not None:
            p = dr.arange(C.UInt32, len(light_index) * blk)
            j = p // blk
            r = dr.gather(C.Float, r, dr.gather(C.UInt32, sel, j) * blk + (p - j * blk))
        c = (compressed.eval_view(i, lights) if lights is not None else compressed.view(i)).array
        d = r - c
        st = dr.concat([C.ordered_sum(d * d), dr.max(r)])
        dr.eval(st)
        e, m = C.to_numpy(st, "float64").tolist()
        sse += e
        peak = max(peak, m)
        per_view.append({"view": i, "theta": reference.view_dirs.theta[i],
                         "phi": reference.view_dirs.phi[i],
                         "rmse": math.sqrt(e / n_view_vals)})
        if progress is not None:
            progress()
    n = n_view_vals * reference.n_views
    mse = sse / n
    for pv in per_view:
        pv["psnr"] = _psnr(peak, pv["rmse"] ** 2)
    size = getattr(compressed, "bytes_on_disk", None)
    if size is None and compressed.path and os.path.isfile(compressed.path):
        size = os.path.getsize(compressed.path)
    texels = reference.width * reference.height
    raw16 = 2 * 3 * texels * reference.n_lights * reference.n_views
    ptm = ptm_rgb_bytes(reference)
    out = {"reference": reference.path, "compressed": compressed.path,
           "kind": getattr(getattr(compressed, "kind", None), "name", compressed.format),
           "rmse": math.sqrt(mse), "mse": mse, "psnr": _psnr(peak, mse), "peak": peak,
           "bytes": size, "raw_float16_bytes": raw16, "ptm_rgb_bytes": ptm,
           "ratio_vs_raw_float16": (raw16 / size) if size else None,
           "ratio_vs_ptm_rgb": (size / ptm) if size else None,
           "n_values": n, "per_view": per_view}
    return out


def _psnr(peak, mse):
    return float("inf") if mse <= 0 else 10.0 * math.log10(peak * peak / mse)


class LightSubsetBTF(FunctionBTF):
    """A BTF restricted to some of its lights (for hold-out encoding)."""

    def __init__(self, btf: BTF, keep):
        keep = list(keep)
        lights = Directions(tuple(btf.light_dirs.theta[j] for j in keep),
                            tuple(btf.light_dirs.phi[j] for j in keep))
        blk = btf.width * btf.height * 3
        sel = C.UInt32(keep)

        def fn(i):
            v = btf.view(i).array
            p = dr.arange(C.UInt32, len(keep) * blk)
            j = p // blk
            out = dr.gather(C.Float, v, dr.gather(C.UInt32, sel, j) * blk + (p - j * blk))
            return C.TensorXf(out, shape=(len(keep), btf.height, btf.width, 3))

        super().__init__(fn, btf.view_dirs, lights, btf.width, btf.height, name=btf.name,
                         cosine_included=btf.cosine_included, meta=btf.meta)
        self.path = btf.path


def holdout_split(n_lights: int, fraction: float):
    """(kept, held-out) light indices: every round(1/F)-th light from index 1 is held out."""
    if not 0.0 < fraction < 1.0:
        raise BTFError(None, f"--holdout {fraction} must lie strictly between 0 and 1")
    step = max(2, int(round(1.0 / fraction)))
    held = list(range(1, n_lights, step))
    kept = [j for j in range(n_lights) if j not in set(held)]
    return kept, held


def holdout_evaluate(reference: BTF, template, fraction: float, *, progress=False) -> dict:
    """Encode ``reference`` without a fraction of its lights like ``template`` (.pwt) does,
    then score only the held-out lights."""
    from .pwt import Target, encode_pwt
    from .pwt.bases import header_options
    from .ptm import encode_ptm
    from .pca import encode_pca
    from pwt_mitsuba.pwtfile import open_pwt
    kept, held = holdout_split(reference.n_lights, fraction)
    sub = LightSubsetBTF(reference, kept)
    h = template.header
    with tempfile.TemporaryDirectory(prefix="pwt-holdout-") as d:
        out = os.path.join(d, "holdout.pwt")
        if template.kind.name == "pwt":
            basis, sizes = header_options(h)
            encode_pwt(sub, out, target=Target("size", template.bytes_on_disk),
                       wavelet=h["wavelet"], depth=h["depth"], bits=h["bits"], basis=basis,
                       progress=progress, **sizes)
        elif template.kind.name in ("ptm-rgb", "ptm-lrgb"):
            encode_ptm(sub, out, kind=template.kind.name, progress=progress)
        else:
            encode_pca(sub, out, components=h["components"], progress=progress)
        enc = open_pwt(out)
        lights = Directions(tuple(reference.light_dirs.theta[j] for j in held),
                            tuple(reference.light_dirs.phi[j] for j in held))
        res = evaluate(reference, enc, lights=lights, light_index=held)
        enc.close()
    res.update({"holdout_fraction": fraction, "held_out_lights": held,
                "compressed": template.path})
    return res


def holdout_interpolation_floor(reference: BTF, fraction: float) -> dict:
    """Held-out-light error of the *uncompressed* data interpolated from the kept lights.

    The held-out lights of :func:`holdout_split` are predicted by barycentric
    interpolation over the Delaunay triangulation of the kept lights in
    paraboloid space (:meth:`pwt_mitsuba.dirmap.DirectionMap.weights`, the
    interpolation of tabulated light functions and of the ``btf`` plugin).
    A tabulated representation cannot interpolate better than this; it is the
    reference for ``--holdout`` scores of ``--basis pca/auto`` and per-view PCA.
    Returns ``rmse`` and ``psnr`` over the held-out lights.
    """
    from pwt_mitsuba.dirmap import DirectionMap
    kept, held = holdout_split(reference.n_lights, fraction)
    d = reference.light_dirs
    sub = Directions(tuple(d.theta[j] for j in kept), tuple(d.phi[j] for j in kept))
    hd = Directions(tuple(d.theta[j] for j in held), tuple(d.phi[j] for j in held))
    wts = DirectionMap(sub).weights(hd.paraboloid())
    blk = reference.width * reference.height * 3
    n = len(held) * blk
    p = dr.arange(C.UInt32, n)
    h = p // blk
    t = p - h * blk
    idx = [C.UInt32([kept[w[0][k]] for w in wts]) for k in range(3)]
    wk = [C.Float([w[1][k] for w in wts]) for k in range(3)]
    tgt = dr.gather(C.UInt32, C.UInt32(held), h) * blk + t
    sse, peak = 0.0, 0.0
    for i in range(reference.n_views):
        y = reference.view(i).array
        pred = C.Float(0.0)
        for k in range(3):
            pred = pred + dr.gather(C.Float, wk[k], h) * dr.gather(
                C.Float, y, dr.gather(C.UInt32, idx[k], h) * blk + t)
        e = dr.gather(C.Float, y, tgt) - pred
        st = dr.concat([C.ordered_sum(e * e), dr.max(y)])
        dr.eval(st)
        a, m = C.to_numpy(st, "float64").tolist()
        sse += a
        peak = max(peak, m)
    mse = sse / (n * reference.n_views)
    return {"rmse": math.sqrt(mse), "psnr": _psnr(peak, mse), "holdout_fraction": fraction,
            "held_out_lights": held}
