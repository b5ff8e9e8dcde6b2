"""Rate-distortion curves: PWT (each wavelet and light basis) vs PTM-RGB, PTM-LRGB, PCA, DFMF.

:func:`rate_distortion` encodes one BTF many times -- PWT with every wavelet
and every ``--basis`` mode (``pwt-<wavelet>``: polynomials only,
``pwt-<wavelet>-auto``: polynomials or principal light functions per subband)
at several size budgets (fractions of the PTM-RGB size, 18 bytes x texels x
views), the two fixed-size PTM baselines, per-view PCA with several
component counts, and UBO2014 DFMF (the truncated SVD the Bonn BTF database
ships, :func:`pwt_mitsuba.formats.ubo2014.write_dfmf`, float16, YUV) with, at
each ratio, the largest K whose file fits the same budget
(:func:`dfmf_components`) -- and scores every file with :func:`encoder.evaluate.evaluate`
(the functions of ``pwt-eval``: RMSE and PSNR over all views x lights x texels x
channels, bytes on disk).  :func:`plot_rd` draws the curves with
:class:`encoder.figure.Canvas` (x = bytes / PTM-RGB bytes on a log axis,
y = PSNR in dB), :func:`rd_markdown` writes the table.

Every point is a real file: its ``bytes`` are the size on disk, and its
``rmse``/``psnr`` come from decoding it again, not from the encoder's estimate.

Example
-------
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> import drjit as dr
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
>>> def view(i):
...     p = dr.arange(C.UInt32, 15 * 16 * 16 * 3)
...     return C.TensorXf(0.3 + 0.2 * dr.sin(C.Float(p) * 0.01 + i), shape=(15, 16, 16, 3))
>>> b = FunctionBTF(view, d, d, 16, 16, name="demo")
>>> rd = rate_distortion(b, ratios=(0.5,), wavelets=("haar",), components=(1,), max_degree=2)
>>> [p["method"] for p in rd["points"]]
['pwt-haar', 'pwt-haar-auto', 'ptm-rgb', 'ptm-lrgb', 'pca', 'dfmf']
>>> all(p["bytes"] > 0 and p["psnr"] > 10 for p in rd["points"])
True
>>> "| pwt-haar |" in rd_markdown(rd)
True
"""

from __future__ import annotations

import math
import os
import tempfile
import time

from pwt_mitsuba.atomic import check_output_path
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.formats.ubo2014 import dfmf_bytes, write_dfmf
from pwt_mitsuba.pwtfile import open_pwt

from .evaluate import evaluate
from .pca import encode_pca
from .ptm import PTM_KINDS, encode_ptm, ptm_rgb_bytes
from .pwt import Target, encode_pwt
from .pwt.options import DEFAULT_CODER

__all__ = ["rate_distortion", "plot_rd", "rd_markdown", "dfmf_components", "DEFAULT_RATIOS",
           "DEFAULT_COMPONENTS", "DEFAULT_WAVELETS", "DEFAULT_BASES", "COLOURS"]

DEFAULT_RATIOS = (0.05, 0.1, 0.25, 0.5, 1.0)
DEFAULT_WAVELETS = ("haar", "cdf53", "cdf97")
DEFAULT_COMPONENTS = (1, 2, 4, 8)
DEFAULT_BASES = ("poly", "auto")

#: Plot colour per method (RGB in [0, 1]).
COLOURS = {
    "pwt-haar": (0.85, 0.45, 0.05),
    "pwt-cdf53": (0.10, 0.60, 0.20),
    "pwt-cdf97": (0.80, 0.10, 0.10),
    "pwt-haar-auto": (0.55, 0.28, 0.0),
    "pwt-cdf53-auto": (0.0, 0.38, 0.10),
    "pwt-cdf97-auto": (0.45, 0.0, 0.0),
    "ptm-rgb": (0.10, 0.25, 0.85),
    "ptm-lrgb": (0.45, 0.65, 0.95),
    "pca": (0.55, 0.20, 0.65),
    "dfmf": (0.0, 0.62, 0.62),
}


def dfmf_components(budget: int, n_views: int, n_lights: int, width: int, height: int,
                    dtype: str = "float16") -> int:
    """The largest K (per channel) whose DFMF file (:func:`write_dfmf` with this
    ``dtype``, YUV) takes at most ``budget`` bytes; 0 when even K = 1 does not fit.

    K stops at the rank bound min(n_views * n_lights, width * height), where
    :func:`write_dfmf` clips it (so there ``dfmf_bytes(K + 1) == dfmf_bytes(K)``).
    Sizes come from :func:`pwt_mitsuba.formats.ubo2014.dfmf_bytes`.

    >>> k = dfmf_components(100_000, 3, 41, 32, 32)
    >>> dfmf_bytes(3, 41, 32, 32, k) <= 100_000 < dfmf_bytes(3, 41, 32, 32, k + 1)
    True
    """
    cap = min(n_views * n_lights, width * height)
    size = lambda k: dfmf_bytes(n_views, n_lights, width, height, k, dtype)  # noqa: E731
    one = size(1)
    if budget < one:
        return 0
    step = size(2) - one if cap >= 2 else 1         # bytes per extra component (linear)
    k = min(cap, 1 + (int(budget) - one) // max(step, 1))
    while k > 1 and size(k) > budget:               # exact check (the estimate is exact)
        k -= 1
    while k < cap and size(k + 1) <= budget:
        k += 1
    return k


def _score_dfmf(btf, path, setting, extra):
    f = open_btf(path)
    try:
        ev = evaluate(btf, f)
    finally:
        f.close()
    ptm = ev["ptm_rgb_bytes"]
    pt = {"method": "dfmf", "setting": setting, "bytes": ev["bytes"],
          "fraction": ev["bytes"] / ptm, "rmse": ev["rmse"], "psnr": ev["psnr"]}
    pt.update(extra)
    return pt


def _score(btf, path, method, setting, extra=None):
    f = open_pwt(path)
    try:
        ev = evaluate(btf, f)
    finally:
        f.close()
    ptm = ev["ptm_rgb_bytes"]
    pt = {"method": method, "setting": setting, "bytes": ev["bytes"],
          "fraction": ev["bytes"] / ptm, "rmse": ev["rmse"], "psnr": ev["psnr"]}
    pt.update(extra or {})
    return pt


def rate_distortion(btf: BTF, *, ratios=DEFAULT_RATIOS, wavelets=DEFAULT_WAVELETS,
                    components=DEFAULT_COMPONENTS, bases=DEFAULT_BASES, workdir=None,
                    progress=False, log=None, dfmf=True, coders=None, **pwt_options) -> dict:
    """Encode ``btf`` with every method and setting and score each file.

    Parameters
    ----------
    ratios : floats
        PWT size budgets as fractions of the PTM-RGB size (``--ratio``).
    wavelets : names
        PWT wavelets, one curve each (per basis mode).
    bases : names
        PWT ``--basis`` modes (``poly``, ``pca``, ``auto``), one curve each per
        wavelet; ``poly`` curves are named ``pwt-<wavelet>``, the others
        ``pwt-<wavelet>-<basis>``.
    coders : names
        PWT ``--coder`` values, one curve each per wavelet and basis mode (default: the
        default coder); ``range`` curves are named with a ``-range`` suffix.
    components : ints
        Per-view PCA component counts, one point each.
    dfmf : bool
        Also the DFMF curve: at each ratio the file of :func:`write_dfmf`
        (float16, YUV) with K = :func:`dfmf_components` of the PWT budget
        (``int(ratio * PTM-RGB bytes)``); a ratio whose K repeats an earlier
        one (the rank bound) adds no point, one that fits no K is ``skipped``.
    workdir : path, optional
        Keep the encoded files there (default: a temporary folder, removed).
    log : callable, optional
        Called with one line of text per finished point.
    **pwt_options
        Passed to :func:`encoder.pwt.encode_pwt` (``depth``,
        ``max_degree``, ``bits``).

    Returns
    -------
    dict
        ``points`` (method, setting, bytes, fraction of PTM-RGB bytes, rmse,
        psnr, encode seconds), ``skipped`` (points that could not be made, with
        the reason), ``ptm_rgb_bytes`` and the BTF's description.
    """
    ratios = sorted(float(r) for r in ratios)
    if not ratios and not components:
        raise BTFError(btf.path, "nothing to measure: no ratios and no PCA components")
    for r in ratios:
        if not r > 0:
            raise BTFError(btf.path, f"--ratios {r}: a ratio must be positive")
    points, skipped = [], []
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="pwt-rd-")
        workdir = tmp.name
    else:
        check_output_path(workdir, inputs=[btf.path], directory=True)   # not an input, nor around / inside one
    os.makedirs(workdir, exist_ok=True)
    say = log or (lambda s: None)

    def add(pt):
        points.append(pt)
        say(f"{pt['method']:10s} {pt['setting']:>10s}  {pt['fraction']:7.4f} x PTM-RGB  "
            f"RMSE {pt['rmse']:.5g}  PSNR {pt['psnr']:.2f} dB")

    try:
        for coder in coders or (DEFAULT_CODER,):
            _pwt_curves(btf, ratios, wavelets, bases, workdir, progress, add, skipped, say,
                        dict(pwt_options, coder=coder))
        _baseline_points(btf, components, workdir, progress, add, skipped)
        if dfmf:
            _dfmf_curve(btf, ratios, workdir, progress, add, skipped, say)
    finally:
        if tmp is not None:
            tmp.cleanup()
    texels = btf.width * btf.height
    return {"input": btf.path, "name": btf.name, "width": btf.width, "height": btf.height,
            "n_views": btf.n_views, "n_lights": btf.n_lights,
            "ptm_rgb_bytes": ptm_rgb_bytes(btf),
            "raw_float16_bytes": 6 * texels * btf.n_lights * btf.n_views,
            "pwt_options": dict(pwt_options), "points": points, "skipped": skipped}


def _pwt_curves(btf, ratios, wavelets, bases, workdir, progress, add, skipped, say,
                pwt_options):
    """One PWT point per wavelet, basis mode and ratio (see :func:`rate_distortion`)."""
    for w in wavelets:
        for basis in bases:
            name = (f"pwt-{w}" if basis == "poly" else f"pwt-{w}-{basis}") + \
                ("-range" if pwt_options.get("coder") == "range" else "")
            for r in ratios:
                out = os.path.join(workdir, f"{name}-r{r:g}.pwt")
                t0 = time.perf_counter()
                try:
                    rep = encode_pwt(btf, out, target=Target("ratio", r), wavelet=w,
                                     basis=basis, progress=progress, **pwt_options)
                except BTFError as e:
                    skipped.append({"method": name, "setting": f"ratio {r:g}",
                                    "reason": e.problem})
                    say(f"{name} ratio {r:g}: skipped ({e.problem})")
                    continue
                add(_score(btf, out, name, f"ratio {r:g}",
                           {"encode_s": time.perf_counter() - t0, "budget_bytes":
                            rep["budget_bytes"], "basis_use": rep["basis_use"]}))


def _baseline_points(btf, components, workdir, progress, add, skipped):
    """The PTM points and one per-view PCA point per K (see :func:`rate_distortion`)."""
    for kind in PTM_KINDS:
        out = os.path.join(workdir, f"{kind}.pwt")
        t0 = time.perf_counter()
        encode_ptm(btf, out, kind=kind, progress=progress)
        add(_score(btf, out, kind, "6 coeff.", {"encode_s": time.perf_counter() - t0}))
    for k in components:
        out = os.path.join(workdir, f"pca-k{k}.pwt")
        t0 = time.perf_counter()
        try:
            encode_pca(btf, out, components=k, progress=progress)
        except BTFError as e:
            skipped.append({"method": "pca", "setting": f"K={k}", "reason": e.problem})
            continue
        add(_score(btf, out, "pca", f"K={k}", {"encode_s": time.perf_counter() - t0}))


def _dfmf_curve(btf, ratios, workdir, progress, add, skipped, say):
    """One DFMF point per ratio (see :func:`rate_distortion`)."""
    ptm = ptm_rgb_bytes(btf)
    done = set()
    for r in ratios:
        budget = int(r * ptm)
        k = dfmf_components(budget, btf.n_views, btf.n_lights, btf.width, btf.height)
        if k == 0:
            one = dfmf_bytes(btf.n_views, btf.n_lights, btf.width, btf.height, 1)
            reason = f"budget {budget} bytes is below a K=1 DFMF ({one} bytes)"
            skipped.append({"method": "dfmf", "setting": f"ratio {r:g}", "reason": reason})
            say(f"dfmf ratio {r:g}: skipped ({reason})")
            continue
        if k in done:
            continue
        done.add(k)
        out = os.path.join(workdir, f"dfmf-k{k}.btf")
        t0 = time.perf_counter()
        try:
            write_dfmf(btf, out, components=k, dtype="float16", color_model=1,
                       progress=None if progress else False)
        except BTFError as e:
            skipped.append({"method": "dfmf", "setting": f"K={k}", "reason": e.problem})
            say(f"dfmf K={k}: skipped ({e.problem})")
            continue
        add(_score_dfmf(btf, out, f"K={k}", {"encode_s": time.perf_counter() - t0,
                                             "budget_bytes": budget, "components": k,
                                             "ratio": r}))


def rd_markdown(rd: dict) -> str:
    """The points as a Markdown table (sorted by method, then size)."""
    head = (f"Rate-distortion of `{rd.get('name') or rd.get('input')}` "
            f"({rd['width']} x {rd['height']} texels, {rd['n_views']} views x "
            f"{rd['n_lights']} lights; PTM-RGB = {rd['ptm_rgb_bytes']} bytes)\n\n"
            "| method | setting | bytes | x PTM-RGB | RMSE | PSNR (dB) |\n"
            "|---|---|---:|---:|---:|---:|\n")
    order = {m: i for i, m in enumerate(COLOURS)}
    rows = sorted(rd["points"], key=lambda p: (order.get(p["method"], 99), p["bytes"]))
    body = "".join(f"| {p['method']} | {p['setting']} | {p['bytes']} | {p['fraction']:.4f} | "
                   f"{p['rmse']:.5g} | {p['psnr']:.2f} |\n" for p in rows)
    for s in rd.get("skipped", []):
        body += f"| {s['method']} | {s['setting']} | -- | -- | -- | skipped: {s['reason']} |\n"
    return head + body


def _nice_step(span, n=6):
    raw = span / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 2.5, 5, 10):
        if m * mag >= raw:
            return m * mag
    return 10 * mag


def _log_ticks(lo, hi):
    ticks = []
    e = math.floor(math.log10(lo)) - 1
    while 10 ** e <= hi * 1.0001:
        for m in (1, 2, 5):
            t = m * 10 ** e
            if lo * 0.9999 <= t <= hi * 1.0001:
                ticks.append(t)
        e += 1
    return ticks


def _fmt(x):
    return f"{x:g}" if x >= 0.01 else f"{x:.1e}"


def _segments(c, segs, width=1):
    """Draw many line segments ``(x0, y0, x1, y1, colour)`` on canvas ``c`` in one kernel."""
    if not segs:
        return
    import drjit as dr
    from pwt_mitsuba import compute as C
    m = int(max(max(abs(s[2] - s[0]), abs(s[3] - s[1])) for s in segs) * 2) + 2
    ww = width * width
    cols = [[float(s[4][k]) for s in segs] for k in range(3)]
    x0, y0, x1, y1 = (C.Float([float(s[k]) for s in segs]) for k in range(4))
    i = dr.arange(C.UInt32, len(segs) * m * ww)
    sid = i // (m * ww)
    r = i - sid * (m * ww)
    t = C.Float(r // ww) / (m - 1)
    o = r % ww
    ox = C.Float(C.Int32(o % width) - width // 2)
    oy = C.Float(C.Int32(o // width) - width // 2)
    ax, ay = dr.gather(C.Float, x0, sid), dr.gather(C.Float, y0, sid)
    xs = ax + (dr.gather(C.Float, x1, sid) - ax) * t + ox
    ys = ay + (dr.gather(C.Float, y1, sid) - ay) * t + oy
    _put(c, xs, ys, sid, cols)


def _markers(c, marks):
    """Draw square markers ``(x, y, colour, half_size)`` on canvas ``c`` in one kernel."""
    if not marks:
        return
    import drjit as dr
    from pwt_mitsuba import compute as C
    side = 2 * max(m[3] for m in marks) + 1
    cols = [[float(m[2][k]) for m in marks] for k in range(3)]
    cx = C.Float([float(round(m[0])) for m in marks])
    cy = C.Float([float(round(m[1])) for m in marks])
    half = C.Int32([int(m[3]) for m in marks])
    i = dr.arange(C.UInt32, len(marks) * side * side)
    mid = i // (side * side)
    r = i - mid * (side * side)
    dx = C.Int32(r % side) - side // 2
    dy = C.Int32(r // side) - side // 2
    h = dr.gather(C.Int32, half, mid)
    inside = (dx >= -h) & (dx <= h) & (dy >= -h) & (dy <= h)
    xs = dr.gather(C.Float, cx, mid) + C.Float(dx)
    ys = dr.gather(C.Float, cy, mid) + C.Float(dy)
    _put(c, xs, ys, mid, cols, inside)


def _put(c, xs, ys, idx, cols, active=True):
    import drjit as dr
    from pwt_mitsuba import compute as C
    X, Y = C.Int32(dr.round(xs)), C.Int32(dr.round(ys))
    ok = (X >= 0) & (X < c.width) & (Y >= 0) & (Y < c.height) & active
    base = (C.UInt32(Y) * c.width + C.UInt32(X)) * 3
    for k in range(3):
        dr.scatter(c.data, dr.gather(C.Float, C.Float(cols[k]), idx), base + k, active=ok)


def plot_rd(rd: dict, path, *, width=960, height=640, title=None, inputs=()):
    """Draw the rate-distortion curves of ``rd`` to a PNG at ``path``.

    x = bytes / PTM-RGB bytes (log scale), y = PSNR (dB); one polyline with
    markers per PWT wavelet, for PCA and for DFMF, single markers for the PTMs; grid,
    labelled axes, a legend and a title.
    """
    from .figure import GLYPH_H, Canvas, text_width
    pts = [p for p in rd["points"] if math.isfinite(p["psnr"])]
    if not pts:
        raise BTFError(os.fspath(path), "no finite rate-distortion point to plot")
    c = Canvas(width, height, background=(1.0, 1.0, 1.0))
    left, right, top, bottom = 90, 230, 60, 70
    pw, ph = width - left - right, height - top - bottom
    xs = [p["fraction"] for p in pts]
    ys = [p["psnr"] for p in pts]
    x_lo, x_hi = min(xs) / 1.25, max(xs) * 1.25
    ystep = _nice_step(max(ys) - min(ys) + 1e-9, 6)
    y_lo = math.floor((min(ys) - 0.5) / ystep) * ystep
    y_hi = math.ceil((max(ys) + 0.5) / ystep) * ystep

    def X(f):
        return left + pw * (math.log(f) - math.log(x_lo)) / (math.log(x_hi) - math.log(x_lo))

    def Y(v):
        return top + ph * (y_hi - v) / (y_hi - y_lo)

    grid, ink = (0.88, 0.88, 0.88), (0.0, 0.0, 0.0)
    thin, thick, marks = [], [], []
    for t in _log_ticks(x_lo, x_hi):
        thin.append((X(t), top, X(t), top + ph, grid))
        s = _fmt(t)
        c.text(int(X(t)) - text_width(s, 2) // 2, top + ph + 8, s, 2, ink)
    y = y_lo
    while y <= y_hi + 1e-9:
        thin.append((left, Y(y), left + pw, Y(y), grid))
        s = f"{y:g}"
        c.text(left - 8 - text_width(s, 2), int(Y(y)) - GLYPH_H, s, 2, ink)
        y += ystep
    for f, lab in ((0.25, "25%"), (0.5, "50%")):
        if x_lo < f < x_hi:
            thin.append((X(f), top, X(f), top + ph, (0.6, 0.6, 0.6)))
            c.text(int(X(f)) + 3, top + 3, lab, 1, (0.4, 0.4, 0.4))
    _segments(c, thin, 1)
    thick += [(left, top, left, top + ph, ink), (left, top + ph, left + pw, top + ph, ink),
              (left + pw, top, left + pw, top + ph, ink), (left, top, left + pw, top, ink)]
    xl = "BYTES / PTM-RGB BYTES (LOG SCALE)"
    c.text(left + pw // 2 - text_width(xl, 2) // 2, height - bottom + 40, xl, 2, ink)
    c.text(left - 70, top - 24, "PSNR (DB)", 2, ink)
    ttl = title or f"RATE-DISTORTION: {rd.get('name') or 'BTF'}  {rd['width']}X{rd['height']}, " \
                   f"{rd['n_views']}X{rd['n_lights']}"
    c.text(left + pw // 2 - text_width(ttl, 2) // 2, 12, ttl, 2, ink)
    methods = [m for m in COLOURS if any(p["method"] == m for p in pts)]
    methods += sorted({p["method"] for p in pts} - set(methods))
    ly = top + 10
    for m in methods:
        col = COLOURS.get(m, (0.3, 0.3, 0.3))
        mp = sorted((p for p in pts if p["method"] == m), key=lambda p: p["fraction"])
        xy = [(X(p["fraction"]), Y(p["psnr"])) for p in mp]
        thick += [(a, b, e, f, col) for (a, b), (e, f) in zip(xy[:-1], xy[1:])]
        marks += [(a, b, col, 4 if len(mp) == 1 else 3) for a, b in xy]
        lx = left + pw + 20
        thick += [(lx, ly + 6, lx + 24, ly + 6, col), (lx, ly + 8, lx + 24, ly + 8, col)]
        marks.append((lx + 12, ly + 7, col, 3))
        c.text(lx + 32, ly, m.upper(), 2, ink)
        ly += 26
    _segments(c, thick, 2)
    _markers(c, marks)
    c.save_png(path, inputs=inputs)
    return c
