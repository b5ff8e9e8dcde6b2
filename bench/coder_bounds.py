"""How much more a range coder could save, measured on a range file's own integers (issue 29).

For each range-coded ``.pwt`` (``pwt-encode --coder range``) and a spread of its views, on
exactly the integers the file holds (``PWTKind.quantised``), with each band less its median:

* **coders**: the file's range words, LZMA2 on the same integers' zig-zag byte planes (what
  ``--coder lzma`` stores), the bands' zeroth-order empirical entropy, and the ideal code
  length of the coder's own model (one Laplace scale index per band, the best of the 63;
  no predictors, no side tables);
* **contexts**: the ideal code length when each value's scale index is its band's plus a
  shift chosen by a *context class* of already-decoded neighbours, the shifts shared by
  the view (12 classes, half-octave steps of the neighbours' normalised magnitude; band
  indices and shifts fit by alternating minimisation), against the per-band model:

  - ``checkerboard``: the 4 spatial neighbours, for the half of each band decoded second;
  - ``causal``: left, up and the two upper diagonals (a sequential coder's bound);
  - ``same term``: the co-located values of the same subband and basis function in the
    earlier colour channels (luma for the first chroma channel, both for the second);
  - ``earlier terms``: the co-located values of every band of the subband decoded before
    (earlier basis functions, any channel, and earlier channels of the same one);

* **decode cost of the best context** (``same term``): the time to form its classes, each
  value's scale index and the grouping by index that a batch decoder needs, against
  ``decode_bands`` of the same view (both in this process, minimum of 3).

``PYTHONPATH=. python bench/coder_bounds.py RANGE.pwt [...] [--views N] [--out
bench/results/coder-bounds]`` writes ``<out>.json`` and ``<out>.md``.  The estimates are
code lengths, not files: they bound what a coder built on them could save.
"""

from __future__ import annotations

import argparse
import lzma
import os
import struct
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402  (a diagnostic over decoded integers: the I/O boundary)

from coders import run_info, write_results  # noqa: E402
from pwt_mitsuba.formats import open_btf  # noqa: E402
from pwt_mitsuba.kinds import rangecode as R  # noqa: E402
from pwt_mitsuba.kinds.pwt import LZMA_FILTERS  # noqa: E402

#: context classes (the last: no context) and the largest magnitude costed exactly
N_CLASSES = 12
MAX_COSTED = 2048
#: candidate shifts of a class's scale index
SHIFTS = range(-24, 25)


def cost_table():
    """``[scale index, |y|]``: bits of ``y`` under each scale index's model (index 0 codes
    only 0)."""
    c = np.zeros((R.N_SCALES, MAX_COSTED + 1))
    v = np.arange(MAX_COSTED + 1)
    for z in range(1, R.N_SCALES):
        a, _, cost = R._model(z)
        c[z] = np.where(v <= a, cost[np.minimum(v, a) + a], cost[-1])
    c[0] = 1e9
    c[0, 0] = 0.0
    return c


def view_integers(kind, i):
    """``(band ids, |y| [bands, h, w], q [bands, hw])`` of view ``i``."""
    ids, q = kind.quantised(i, kind.payload(i))
    h, w = kind.height >> kind.depth, kind.width >> kind.depth
    q = np.asarray(q, dtype=np.int64).reshape(len(ids), h * w)
    med = np.median(q, axis=1).round().astype(np.int64)
    return list(ids), np.abs(q - med[:, None]).reshape(len(ids), h, w), q


def _classify(act, ref):
    r = np.log2((act + 0.5) / (ref + 0.5))
    return np.clip(np.floor(2.0 * r) + (N_CLASSES - 1) // 2, 0, N_CLASSES - 2).astype(np.int64)


def _neighbours(x, causal):
    p = np.pad(x, 1)
    if causal:
        return (p[1:-1, :-2] + p[:-2, 1:-1] + 0.5 * (p[:-2, :-2] + p[:-2, 2:])) / 3.0
    n = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:]
    one = np.pad(np.ones_like(x), 1)
    return n / (one[:-2, 1:-1] + one[2:, 1:-1] + one[1:-1, :-2] + one[1:-1, 2:])


def context_classes(name, ay, ids, n_sub):
    """Per band the class of each value under context ``name`` (``N_CLASSES - 1``: none)."""
    pos = {b: j for j, b in enumerate(ids)}
    out = np.full(ay.shape, N_CLASSES - 1, dtype=np.int64)
    for j, b in enumerate(ids):
        kc, s = divmod(b, n_sub)
        k, ch = divmod(kc, 3)
        x = ay[j].astype(float)
        m = x.mean()
        if name in ("checkerboard", "causal"):
            act = _neighbours(x, name == "causal")
            cls = _classify(act, m)
            if name == "checkerboard":
                rr, cc = np.indices(x.shape)
                cls = np.where((rr + cc) % 2 == 1, cls, N_CLASSES - 1)
            out[j] = cls
            continue
        if name == "same term":
            prev = [pos[(k * 3 + c2) * n_sub + s] for c2 in range(ch)
                    if (k * 3 + c2) * n_sub + s in pos]
        else:
            prev = [pos[bb] for bb in ids if bb % n_sub == s and (
                (bb // n_sub) // 3 < k or ((bb // n_sub) // 3 == k and (bb // n_sub) % 3 < ch))]
        prev = [p for p in prev if ay[p].any()]
        if prev:
            act = sum(ay[p] / ay[p].mean() for p in prev) / len(prev)
            out[j] = _classify(act * m, m)
    return out


def _fit(hists, table):
    """Bits of bands with per-class histograms ``hists`` ``[bands, classes, |y|]``: one
    scale index per band (``base``), and with per-class shifts shared by the bands
    (``context``; the no-context class is not shifted)."""
    cc = np.einsum("zv,bcv->bcz", table, hists)              # [bands, classes, z]
    total = hists.sum(1)
    per_band = table @ total.T                              # [z, bands]
    zb = per_band.argmin(0)
    base = per_band.min(0)
    nb = len(zb)
    rows = np.arange(nb)
    shift = np.zeros(N_CLASSES, dtype=np.int64)
    for _ in range(3):
        for c in range(N_CLASSES - 1):
            costs = [cc[rows, c, np.clip(zb + d, 1, R.N_SCALES - 1)].sum() for d in SHIFTS]
            shift[c] = list(SHIFTS)[int(np.argmin(costs))]
        cand = np.stack([cc[rows[:, None], np.arange(N_CLASSES)[None, :],
                            np.clip(z + shift[None, :], 1, R.N_SCALES - 1)].sum(1)
                         for z in range(1, R.N_SCALES)])
        zb = cand.argmin(0) + 1
    ctx = cc[rows[:, None], np.arange(N_CLASSES)[None, :],
             np.clip(zb[:, None] + shift[None, :], 1, R.N_SCALES - 1)].sum(1)
    zero = total[:, 1:].sum(1) == 0
    return float(np.where(zero, 0.0, base).sum()), float(np.where(zero, 0.0, ctx).sum())


def _hists(ay, cls):
    nb = len(ay)
    flat = np.minimum(ay.reshape(nb, -1), MAX_COSTED)
    c = cls.reshape(nb, -1)
    key = (np.arange(nb)[:, None] * N_CLASSES + c) * (MAX_COSTED + 1) + flat
    return np.bincount(key.ravel(), minlength=nb * N_CLASSES * (MAX_COSTED + 1)).reshape(
        nb, N_CLASSES, MAX_COSTED + 1).astype(np.float64)


def same_term_cost_s(ay, ids, n_sub, zb):
    """Seconds to form the ``same term`` classes with integer arithmetic, each value's scale
    index and the order a batch decoder would decode them in (grouped by index)."""
    t = time.perf_counter()
    hw = ay.shape[1] * ay.shape[2]
    x = ay.reshape(len(ids), hw)
    ida = np.asarray(ids)
    kc, s = np.divmod(ida, n_sub)
    k, ch = np.divmod(kc, 3)
    key = k * n_sub + s
    tot = x.sum(1)
    edges = np.array([int(256 * 2 ** ((c - 5) / 2)) for c in range(N_CLASSES - 2)])
    shift = np.arange(N_CLASSES - 1) - (N_CLASSES - 1) // 2
    for c in (1, 2):
        tgt = np.flatnonzero(ch == c)
        acc = np.zeros((len(tgt), hw), np.int64)
        cnt = np.zeros(len(tgt), np.int64)
        for c2 in range(c):
            src_of = dict(zip(key[ch == c2].tolist(), np.flatnonzero(ch == c2).tolist()))
            src = np.array([src_of.get(kk, -1) for kk in key[tgt].tolist()], dtype=np.int64)
            ok = (src >= 0) & (tot[np.maximum(src, 0)] > 0)
            r, sj = np.flatnonzero(ok), src[ok]
            acc[r] += (x[sj] * (hw * 256)) // tot[sj][:, None]
            cnt[r] += 1
        acc //= np.maximum(cnt, 1)[:, None]
        cls = np.searchsorted(edges, acc, side="right")
        z = np.clip(zb[tgt][:, None] + shift[cls], 1, R.N_SCALES - 1).astype(np.uint8).ravel()
        np.argsort(z, kind="stable")
        np.bincount(z, minlength=R.N_SCALES)
    return time.perf_counter() - t


def measure(path, n_views):
    f = open_btf(path)
    kind = f.kind
    if kind.codec not in R.CODECS:
        raise SystemExit(f"{path}: not range coded (codec {kind.codec!r})")
    n_sub = 4 ** kind.depth
    h, w = kind.height >> kind.depth, kind.width >> kind.depth
    views = sorted(set(np.linspace(0, f.n_views - 1, min(n_views, f.n_views)).round()
                       .astype(int).tolist()))
    table = cost_table()
    names = ("checkerboard", "causal", "same term", "earlier terms")
    acc = {"range_words": 0, "lzma_planes": 0, "entropy0": 0.0, "laplace": 0.0,
           "values": 0, **{n: 0.0 for n in names}, "decode_s": 0.0, "context_s": 0.0}
    for i in views:
        blk = kind._blocks(i)
        (t,) = struct.unpack_from("<I", blk)
        (fn,) = struct.unpack_from("<I", blk, 4 + t)
        acc["range_words"] += len(blk) - 8 - t - fn
        ids, ay, q = view_integers(kind, i)
        u = ((q << 1) ^ (q >> 63)).astype(np.uint32).ravel()
        nbytes = (kind.bits + 7) // 8                    # the LZMA block's byte planes
        planes = b"".join(((u >> (8 * b)) & 255).astype(np.uint8).tobytes()
                          for b in range(nbytes))
        acc["lzma_planes"] += len(lzma.compress(planes, format=lzma.FORMAT_RAW,
                                                filters=LZMA_FILTERS))
        for row in q:
            _, c = np.unique(row, return_counts=True)
            acc["entropy0"] -= float((c * np.log2(c / c.sum())).sum()) / 8
        acc["values"] += q.size
        base = None
        for n in names:
            b, c = _fit(_hists(ay, context_classes(n, ay, ids, n_sub)), table)
            base = b
            acc[n] += c / 8
        acc["laplace"] += base / 8
        # decode cost: the context's classes against decoding the same view
        side, words = R.encode_bands(q, h, w)
        zb = np.frombuffer(side, np.uint8, len(ids), 2 * len(ids)).astype(np.int64)
        dec, ctx = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            R.decode_bands(side, words, len(ids), h, w, 1 << 30)
            dec.append(time.perf_counter() - t0)
            ctx.append(same_term_cost_s(ay, ids, n_sub, zb))
        acc["decode_s"] += min(dec)
        acc["context_s"] += min(ctx)
    out = {"input": "/".join(os.path.abspath(path).split(os.sep)[-2:]), "views": views, "size": [f.width, f.height],
           "n_views": f.n_views, **acc,
           "range_over_entropy0": acc["range_words"] / acc["entropy0"],
           "lzma_over_entropy0": acc["lzma_planes"] / acc["entropy0"],
           "range_over_lzma": acc["range_words"] / acc["lzma_planes"],
           "context_saving": {n: 1 - acc[n] / acc["laplace"] for n in names},
           "context_decode_cost": acc["context_s"] / acc["decode_s"]}
    f.close()
    return out


def markdown(res) -> str:
    lines = [
        f"Coder bounds on range files' own integers (`bench/coder_bounds.py`, "
        f"{res['machine']}, {res['date']}): bytes per view set, each band less its median. "
        "*Context*: the ideal code length when a value's Laplace scale index is its band's "
        "plus a per-view shift chosen by the class of already-decoded neighbours (12 classes), "
        "against one index per band; *decode cost*: forming the `same term` classes, indices "
        "and grouping, over `decode_bands` of the same views.  H0: the bands' zeroth-order "
        "empirical entropy (a periodic band's predictor codes far below it).", "",
        "| input | views | range words / H0 | LZMA planes / H0 | range words / LZMA planes | "
        "checkerboard | causal | same term | earlier terms | decode cost of same term |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    for o in res["inputs"]:
        cs = o["context_saving"]
        lines.append(
            f"| {o['input']} ({o['size'][0]}^2) | {len(o['views'])} | "
            f"{o['range_over_entropy0']:.3f} | {o['lzma_over_entropy0']:.3f} | "
            f"{o['range_over_lzma']:.3f} | "
            + " | ".join(f"{100 * cs[n]:.1f} %" for n in
                         ("checkerboard", "causal", "same term", "earlier terms"))
            + f" | +{100 * o['context_decode_cost']:.0f} % |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("inputs", nargs="+", help="range-coded .pwt files")
    p.add_argument("--views", type=int, default=8, help="views per file, spread (8)")
    p.add_argument("--out", default=os.path.join(HERE, "results", "coder-bounds"))
    a = p.parse_args(argv)
    res = dict(run_info(), inputs=[])
    for path in a.inputs:
        print(f"{path} ...", file=sys.stderr, flush=True)
        res["inputs"].append(measure(path, a.views))
    write_results(a.out, res, markdown(res))


if __name__ == "__main__":
    main()
