"""Describe a BTF file: format, sizes, direction tables, value range, bytes.

Example
-------
>>> import tempfile, os
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba.formats import write_btf
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
>>> p = os.path.join(tempfile.mkdtemp(), "t.rbtf")
>>> write_btf(FunctionBTF(lambda i: C.full((3, 2, 2, 3), 0.5), d, d, 2, 2), p)
>>> s = describe(p)
>>> s["format"], s["n_views"], s["value_range"]
('rawbtf', 3, [0.5, 0.5])
"""

from __future__ import annotations

import os

import drjit as dr

from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.progress import Progress

__all__ = ["describe", "bytes_on_disk", "value_range", "subband_bases", "render_planes",
           "render_store"]


def bytes_on_disk(path) -> int:
    """Size of a file, or the total size of the files in a folder."""
    path = os.fspath(path)
    if os.path.isdir(path):
        total = 0
        for root, _, files in os.walk(path):
            for f in files:
                total += os.path.getsize(os.path.join(root, f))
        return total
    return os.path.getsize(path)


def value_range(btf, progress: bool = False) -> list:
    """[min, max] over every view, light, texel and channel (decodes each view once)."""
    lo, hi = float("inf"), float("-inf")
    p = Progress(btf.n_views, "range: views", enabled=progress)
    for _, t in btf.views():
        a = t.array
        mn, mx = dr.min(a, axis=None), dr.max(a, axis=None)
        lo, hi = min(lo, float(mn[0] if hasattr(mn, "__len__") else mn)), \
            max(hi, float(mx[0] if hasattr(mx, "__len__") else mx))
        p.update()
    return [lo, hi]


def subband_bases(btf) -> list:
    """Per view of a ``pwt`` file: which light basis each (subband, channel) uses.

    Returns one dict per view: ``view``, ``functions`` (tabulated principal
    functions stored), ``counts`` (``poly``/``pca``/``pruned``) and ``bases``,
    a dict from subband path (e.g. ``"ad"``) to the bases of its 3 opponent
    channels (``"poly<d>"``, ``"pca<k>"`` or ``"pruned"``).
    """
    from pwt_mitsuba.wavelets import subband_paths
    paths = subband_paths(btf.kind.depth)
    out = []
    for i in range(btf.n_views):
        b = btf.kind.bases(i)
        k, _ = btf.kind.pca_functions(i)
        counts = {"poly": 0, "pca": 0, "pruned": 0}
        for x in b:
            counts["pca" if x.startswith("pca") else ("poly" if x.startswith("poly")
                                                      else "pruned")] += 1
        out.append({"view": i, "functions": k, "counts": counts,
                    "bases": {p or "root": b[3 * s:3 * s + 3] for s, p in enumerate(paths)}})
    return out


def render_planes(btf, bases=None) -> dict:
    """Coefficient planes the ``pwt`` BSDF stores per view for a ``pwt`` file.

    One plane per light function and opponent channel that any band uses
    (polynomial degree d uses the first ``cum[d + 1]`` functions, t principal
    functions the first t).  Returns ``planes`` and, per channel,
    ``max_degree`` (-1: none) and ``principal``; the lookup cost grows with
    ``planes`` (``pwt-encode --max-planes`` caps it).
    """
    from .pwt import channel_maxima, count_planes
    bases = bases if bases is not None else subband_bases(btf)
    labels = [x for vb in bases for group in vb["bases"].values() for x in group]
    dmax, tmax = channel_maxima(
        [int(x[4:]) if x.startswith("poly") else -1 for x in labels],
        [int(x[3:]) if x.startswith("pca") else 0 for x in labels])
    return {"planes": count_planes(btf.kind.cum, (dmax, tmax)), "max_degree": dmax,
            "principal": tmax}


def render_store(btf) -> dict:
    """What the ``pwt`` BSDF holds to render a ``.pwt`` file at its defaults (``store``
    auto): the principal-plane store of the file's rank (:mod:`pwt_mitsuba.principal`),
    every mip level; ``ptm-lrgb`` renders from its coefficient planes instead."""
    from pwt_mitsuba import principal as PR
    from pwt_mitsuba.plugins.mipmaps import max_levels
    if not PR.is_linear(btf.kind):
        return {"store": "coefficients"}
    levels = max_levels(btf.height, btf.width)
    n = PR.store_bytes(btf.render_rank, btf.n_views, btf.n_lights, btf.height, btf.width,
                       levels)
    return {"store": "principal", "rank": btf.render_rank,
            "rank_source": "file" if btf.render is not None else "default", "bytes": n,
            "bytes_per_texel_view": n / (btf.n_views * btf.width * btf.height),
            "mip_levels": levels, "over_file": n / max(1, btf.bytes_on_disk),
            # the principal subspace in the header: the store is built in one read of
            # each view; without, the plugin solves it at load (two reads)
            "subspace": "stored" if btf.render_rotation is not None else "solved at load",
            # how the header keeps it: float16, or range coded like a range file's bands
            "subspace_format": (btf.render["rotation"]["format"]
                                if btf.render_rotation is not None else None)}


def describe(path, *, with_range: bool = True, progress: bool = False,
             with_bases: bool = True) -> dict:
    """Everything ``pwt-info`` reports, as a JSON-ready dict.

    For ``pwt`` files ``subband_bases`` lists, per view, the light basis of
    every subband (:func:`subband_bases`) unless ``with_bases`` is false.
    """
    with open_btf(path) as btf:
        s = btf.summary()
        if with_bases and getattr(getattr(btf, "kind", None), "name", None) == "pwt":
            s["subband_bases"] = subband_bases(btf)
            s["render_planes"] = render_planes(btf, s["subband_bases"])
        if getattr(btf, "format", None) == "pwt":
            s["render_store"] = render_store(btf)
        s["bytes"] = bytes_on_disk(path)
        s["path"] = os.fspath(path)
        s["value_range"] = value_range(btf, progress) if with_range else None
        s["meta"] = btf.meta
    return s
