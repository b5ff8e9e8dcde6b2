"""How small can the ``pwt`` BSDF's render store get? A bound for "principal planes" (issue 27).

    python bench/render_store_study.py [--size 32 [64]] [--materials corduroy ...] [--spp 1]
                                       [--data bench-data] [--append]
                                       [--out bench/results/render_store_study.json]

Today the ``pwt`` BSDF stores every coefficient plane that some view uses, as half
floats with all mip levels (36-69 planes, 86-150 bytes per texel per view).  This
script measures one candidate that would replace it, *principal planes*, without
changing the renderer: per view ``v``,

* ``X`` ``[m, H*W]`` are the view's planes (``m = 3 n_funcs``: light function x opponent
  channel, :meth:`PWTBTF.coefficients`) and ``A = Q (x) OPPONENT`` ``[3L, m]`` the linear
  map to RGB at the ``L`` measured lights (``Q = f.kind.light_matrix(lights, v)``), so
  ``Y = A X`` are the file's decoded values (what ``pwt-eval`` scores);
* ``A = Qo (R (x) I)`` with ``Q = Qo R`` (Cholesky QR, twice, in double precision;
  ``Qo (x) OPPONENT`` has orthonormal columns), ``Z = (R (x) I) X``, so ``|Y| = |Z|``;
* ``E`` = the top-``K`` eigenvectors of ``Z Z^T = (R (x) I) X X^T (R (x) I)^T``
  (``m x m``; :func:`encoder.subspace.batch_top_eigvecs`, batched over the views);
* principal planes ``P = E^T Z`` ``[k, H*W]`` and a per-light table ``W = (Qo (x) OPPONENT) E``
  ``[3L, k]``: ``W P`` is the best rank-``k`` approximation of ``Y`` (a lookup blends the
  table rows of its 3 light corners, as the ground truth blends its measured lights);
* quantised: each plane to 8 bits (or 16 bits for the first one, 8 for the rest) over
  its per-view range, ``P ~ s q + lo``; the table holds ``W diag(s)`` and the bias row
  ``W lo`` as half floats (``3L x (k + 1)`` per view).  The float variant keeps float32
  planes and table (the bound of the rank alone).

It reports, per material (built-in synthetic, ``--size`` texels, UBO 81 x 81,
``encoder.synth.generate(..., spp=1)`` cached in ``--data``, encoded by
:func:`encoder.pwt.encode_pwt` at its defaults, ratio 0.25):

* today: file bytes, the ``pwt`` BSDF's ``texture_bytes()`` per texel per view, the
  file's RMSE against the ground truth (:func:`encoder.evaluate.evaluate`: every view x
  measured light x texel x channel), and the RMSE of today's half-float store at the
  measured lights (half planes and half tabulated functions, full resolution);
* the candidate for k = 1 .. 16 and per quantisation: RMSE against the ground truth (same
  values as ``pwt-eval``), its ratio to the file's RMSE, bytes per texel per view
  (``bits / 8`` per plane x the mip pyramid's ``sum 4^-l`` + the table), the smallest k
  within ``--tolerance`` (1.10) x the file's RMSE, and whether it fits ``--budget`` (16)
  bytes; also k chosen per view by an energy fraction;
* the same with the rotation ``E`` from a Gram matrix of a deterministic texel
  subsample (a Weyl sequence over the texels; the error is measured on all texels);
* times: decoding every view's planes (what the plugin's load does first) and computing
  the representation from the file (decode included), full and subsampled Gram, as
  ratios measured in the same run after a warm-up (Dr.Jit kernels compiled), best of
  ``--repeat``.

Only the full-resolution level is scored: the coarse mip levels (the plugin's are
partial wavelet reconstructions, a linear filter of each plane, so they commute with
``P = E^T Z``) are counted in the bytes, not measured.  Errors are at the measured lights
and views (texel centres), where a lookup returns table rows and planes exactly.

Writes ``--out`` (JSON, every number) and the Markdown beside it (``bench/tables.py``).
Runs on the compute backend (Dr.Jit); 32 x 32: ~2 min per material for the data, ~1 min
for the study on 2 shared cores.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import drjit as dr  # noqa: E402

from pwt_mitsuba import compute as C  # noqa: E402
from pwt_mitsuba.errors import BTFError  # noqa: E402
from pwt_mitsuba.kinds import OPPONENT  # noqa: E402

MATERIALS = ("corduroy", "leather", "brushed_metal", "pebbles", "glazed_tiles")
DIRECTIONS, SPP, DEPTH, SEED, RATIO = "ubo81", 1, 3, 0, 0.25
KS = (4, 6, 8, 10, 12, 16)                     # the k the tables show (JSON: 1 .. K_MAX)
K_MAX = 16
MODES = {"float": None, "q8": "8", "q16_8": "16+8"}
MODE_LABEL = {"float": "float32 planes", "q8": "8-bit planes", "q16_8": "16 + 8-bit planes"}
FRACTIONS = (0.99, 0.995, 0.998, 0.999, 0.9999)
SUB_FRACTIONS = (0.25, 0.0625)                 # texel subsample of the Gram, x H*W
SUB_CAP = 16384

F64, T64 = C._mod.Float64, C._mod.TensorXf64
F16 = C._mod.Float16
F32, T32, U32 = C.Float, C.TensorXf, C.UInt32


def log(s):
    print(s, file=sys.stderr, flush=True)


# -- data ---------------------------------------------------------------------------------
def dataset(data_dir, material, size, spp=1):
    """The cached ground truth of ``material`` at ``size`` (generated on first use)."""
    from pwt_mitsuba.formats import open_btf, write_btf
    path = os.path.join(data_dir, f"study-{material}-{size}-spp{spp}.rbtf")
    if not os.path.exists(path):
        from encoder.synth import generate
        os.makedirs(data_dir, exist_ok=True)
        log(f"{material}: generating {os.path.relpath(path, ROOT)} ({size} x {size}, "
            f"{DIRECTIONS}, spp {spp}) ...")
        t0 = time.perf_counter()
        write_btf(generate(material, size=size, directions=DIRECTIONS, spp=spp, depth=DEPTH,
                           seed=SEED, progress=sys.stderr.isatty()), path)
        log(f"{material}: generated in {time.perf_counter() - t0:.0f} s")
    btf = open_btf(path)
    m = btf.meta
    got = {k: m.get(k) for k in ("spp", "depth", "seed")}
    name = (m.get("material") or {}).get("name")
    if (got != {"spp": spp, "depth": DEPTH, "seed": SEED} or name != material
            or (btf.width, btf.height) != (size, size) or btf.n_views != 81
            or btf.n_lights != 81):
        raise BTFError(path, "cached BTF does not match the study's settings; delete it "
                             "to regenerate")
    return path


def encoded(ref_path):
    """The default PWT encode of ``ref_path`` (cached beside it)."""
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats import open_btf
    path = os.path.splitext(ref_path)[0] + f"-r{RATIO}.pwt"
    if (not os.path.exists(path)) or os.path.getmtime(path) < os.path.getmtime(ref_path):
        log(f"  encoding {os.path.relpath(path, ROOT)} (encode_pwt defaults, ratio {RATIO})")
        t0 = time.perf_counter()
        encode_pwt(open_btf(ref_path), path, target=Target("ratio", RATIO), progress=False)
        log(f"  encoded in {time.perf_counter() - t0:.0f} s")
    return path


def today(ref_path, pwt_path):
    """File bytes, RMSE vs the ground truth, and the ``pwt`` BSDF's render store."""
    import mitsuba as mi
    from encoder.evaluate import evaluate
    from pwt_mitsuba.formats import open_btf
    ev = evaluate(open_btf(ref_path), open_btf(pwt_path))
    mi.set_variant("llvm_ad_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    b = mi.load_dict({"type": "pwt", "filename": pwt_path})
    tb = int(b.texture_bytes())
    n = b.w * b.h * b.n_views
    out = {"file_bytes": ev["bytes"], "file_rmse": ev["rmse"], "file_psnr": ev["psnr"],
           "peak": ev["peak"], "texture_bytes": tb, "bytes_per_texel_view": tb / n,
           "file_bytes_per_texel_view": ev["bytes"] / n, "planes_stored": len(b.plane_ids),
           "planes_total": b.n_basis * b.n_colour, "mip_levels": b.levels,
           "tabulated_functions": b.K, "render_over_file": tb / ev["bytes"]}
    del b
    return out


# -- the representation -------------------------------------------------------------------
def _opp9():
    return F64([OPPONENT[o][c] for o in range(3) for c in range(3)])


def kron_opp(Q, V, L, n):
    """``[V, L, n]`` -> ``[V, 3L, 3n]``: entry ``(l*3 + c, t*3 + o) = Q[l, t] OPPONENT[o][c]``
    (the map from opponent planes ``t*3 + o`` to RGB at light ``l``, channel ``c``)."""
    rows, m = 3 * L, 3 * n
    p = dr.arange(U32, V * rows * m)
    v = p // (rows * m)
    rem = p - v * (rows * m)
    r = rem // m
    col = rem - r * m
    l, c = r // 3, r % 3
    t, o = col // 3, col % 3
    T = T64 if isinstance(Q, T64) else T32
    Fl = F64 if T is T64 else F32
    val = dr.gather(Fl, Q.array, (v * L + l) * n + t) * Fl(dr.gather(F64, _opp9(), o * 3 + c))
    return T(val, shape=(V, rows, m))


def kron_eye(R, V, n):
    """``[V, n, n]`` -> ``[V, 3n, 3n]``: ``R (x) I3`` in the plane order ``t*3 + o``."""
    m = 3 * n
    p = dr.arange(U32, V * m * m)
    v = p // (m * m)
    rem = p - v * (m * m)
    a, b = rem // m, rem % m
    val = dr.gather(F64, R.array, (v * n + a // 3) * n + b // 3)
    return T64(dr.select(a % 3 == b % 3, val, 0.0), shape=(V, m, m))


def weyl_texels(hw, count):
    """``count`` distinct texels of ``hw`` (a power of 2 or not), spread by a Weyl sequence."""
    if count >= hw:
        return None
    step = int(round(hw * (math.sqrt(5.0) - 1.0) / 2.0))
    while math.gcd(step, hw) != 1:
        step += 1
    return U32([(j * step) % hw for j in range(count)])


def decode(f, views):
    """Planes ``[V, m, HW]`` (float32) of ``views``: what the plugin decodes at load."""
    arrs = []
    for i in views:
        c = f.kind.coefficients(i)
        dr.eval(c)
        arrs.append(c.array)
    hw = f.width * f.height
    return T32(dr.concat(arrs) if len(arrs) > 1 else arrs[0],
               shape=(len(views), 3 * f.kind.n_funcs, hw))


def light_matrices(f, views):
    """``Q`` ``[V, L, n_funcs]`` (float32, as the decoder evaluates it)."""
    arrs = [f.kind.light_matrix(f.light_dirs, i).array for i in views]
    return T32(dr.concat(arrs) if len(arrs) > 1 else arrs[0],
               shape=(len(views), f.n_lights, f.kind.n_funcs))


def represent(X, Q, K, iters, texels=None):
    """The principal planes of a chunk of views.

    ``X`` ``[V, m, HW]``, ``Q`` ``[V, L, n]``; ``texels`` (optional ``UInt32``) the texels
    of the Gram.  Returns ``dict(P [V, K, HW] float64, W [V, 3L, K] float64, lam [V][K],
    trace [V], times)``; ``lam`` and ``trace`` from the Gram used, ``times`` the seconds of
    the stages (QR of the light matrices, Gram, eigenvectors, planes and table).
    """
    from pwt_mitsuba.subspace import batch_top_eigvecs, cholqr
    V, m, hw = X.shape
    _, L, n = Q.shape
    times, t0 = {}, [time.perf_counter()]

    def lap(name, *xs):                         # stage times (evaluated, synchronised)
        dr.eval(*xs)
        dr.sync_thread()
        t = time.perf_counter()
        times[name] = times.get(name, 0.0) + t - t0[0]
        t0[0] = t
    Q64 = T64(F64(Q.array), shape=Q.shape)
    Qo = cholqr(cholqr(Q64, V, L, n), V, L, n)             # orthonormal (0: dependent)
    R = dr.matmul(Qo, Q64, At=True)                          # Q = Qo R
    Rk = kron_eye(R, V, n)                                   # [V, m, m]
    lap("qr", Qo, Rk)
    X64 = T64(F64(X.array), shape=X.shape)
    if texels is None:
        Xg = X64
    else:
        ns = len(texels)
        p = dr.arange(U32, V * m * ns)
        row = p // ns
        Xg = T64(dr.gather(F64, X64.array, row * hw + dr.gather(U32, texels, p - row * ns)),
                 shape=(V, m, ns))
    G = dr.matmul(Xg, Xg, Bt=True)                           # X X^T  [V, m, m]
    Gz = dr.matmul(dr.matmul(Rk, G), Rk, Bt=True)            # Z Z^T
    lap("gram", Gz)
    E = batch_top_eigvecs(Gz, K, iters=iters)                # host: [V][m][K]
    E = T64(F64([x for b in E for r in b for x in r]), shape=(V, m, K))
    GE = dr.matmul(Gz, E)
    lam = dr.sum(T64(E.array * GE.array, shape=(V, m, K)), axis=1)       # [V, K]
    idx = dr.arange(U32, V * m)
    tr = dr.block_reduce(dr.ReduceOp.Add,
                         dr.gather(F64, Gz.array, (idx // m) * (m * m) + (idx % m) * (m + 1)), m)
    lap("eigen", E, lam, tr)
    P = dr.matmul(dr.matmul(E, Rk, At=True), X64)           # E^T (R (x) I) X   [V, K, HW]
    W = dr.matmul(kron_opp(Qo, V, L, n), E)                 # (Qo (x) OPP) E    [V, 3L, K]
    lap("planes", P, W)
    lam_h = C.to_numpy(lam.array, "float64").reshape(V, K).tolist()
    return {"P": P, "W": W, "lam": lam_h, "trace": C.to_numpy(tr, "float64").tolist(),
            "times": times}


def quantise(P, mode):
    """``P`` ``[V, K, HW]`` -> ``(u [V, K, HW] float32, s [V*K], lo [V*K])`` (``mode`` 8 or
    16+8): ``u = q / (2^bits - 1)`` in [0, 1] with integer ``q`` (what a UNORM texture
    returns), ``P ~ s u + lo`` per (view, plane), ``s = hi - lo``.  (Folding ``s`` as
    ``range / 65535`` into a half-float table would make 16-bit planes' entries subnormal.)"""
    V, K, hw = P.shape
    P32 = F32(P.array)
    lo = dr.block_reduce(dr.ReduceOp.Min, P32, hw)
    hi = dr.block_reduce(dr.ReduceOp.Max, P32, hw)
    plane = dr.arange(U32, V * K) % K
    levels = dr.select((plane == 0) & (mode == "16+8"), 65535.0, 255.0)
    s = hi - lo
    p = dr.arange(U32, V * K * hw)
    j = p // hw
    sj, loj, lj = dr.gather(F32, s, j), dr.gather(F32, lo, j), dr.gather(F32, levels, j)
    q = dr.select(sj > 0, dr.clip(dr.round((P32 - loj) / dr.select(sj > 0, sj, 1.0) * lj),
                                  0.0, lj), 0.0) / lj
    dr.eval(q, s, lo)
    return T32(q, shape=(V, K, hw)), s, lo


def column_mask(V, rows, K, kv):
    """``[V * rows * K]`` 1/0: column ``< kv[v]`` of matrix ``v``."""
    p = dr.arange(U32, V * rows * K)
    v = p // (rows * K)
    col = p % K
    return dr.select(col < dr.gather(U32, U32(list(kv)), v), 1.0, 0.0)


def table_for(W, kv, quant):
    """The per-light table ``[V, 3L, K]`` (columns past ``kv[v]`` zero) and its bias row
    ``[V * 3L]`` (``None`` for float planes): half floats for quantised planes."""
    V, rows, K = W.shape
    Wf = F32(W.array) * column_mask(V, rows, K, kv)
    if quant is None:
        return T32(Wf, shape=(V, rows, K)), None
    _, s, lo = quant
    p = dr.arange(U32, V * rows * K)
    j = (p // (rows * K)) * K + p % K                        # (view, plane)
    Ws = F32(F16(Wf * dr.gather(F32, s, j)))
    bias = dr.block_reduce(dr.ReduceOp.Add, Wf * dr.gather(F32, lo, j), K)   # [V * rows]
    return T32(Ws, shape=(V, rows, K)), F32(F16(bias))


def sse(Wt, Pt, bias, gt):
    """Sum of squared differences of ``Wt Pt (+ bias per row)`` and ``gt`` (same layout)."""
    Y = dr.matmul(Wt, Pt)                                    # [V, 3L, HW]
    y = Y.array
    if bias is not None:
        y = y + dr.gather(F32, bias, dr.arange(U32, dr.width(y)) // Y.shape[2])
    d = F64(y - gt)
    r = dr.sum(d * d)
    dr.eval(r)
    return float(r[0])


def ground_truth(ref, views):
    """Reference views in the layout ``[V, 3L (l*3 + c), HW]`` (float32)."""
    arrs = []
    L, hw = ref.n_lights, ref.width * ref.height
    p = dr.arange(U32, 3 * L * hw)
    r, t = p // hw, p % hw
    src = ((r // 3) * hw + t) * 3 + r % 3
    for i in views:
        a = dr.gather(F32, ref.view(i).array, src)
        dr.eval(a)
        arrs.append(a)
    return dr.concat(arrs) if len(arrs) > 1 else arrs[0]


def k_from_energy(lam, tr, frac, K):
    """Per view: the smallest k whose eigenvalues hold ``frac`` of the energy (<= K)."""
    out = []
    for lv, t in zip(lam, tr):
        acc, k = 0.0, K
        for j, x in enumerate(lv):
            acc += x
            if acc >= frac * t:
                k = j + 1
                break
        out.append(k)
    return out


# -- bytes --------------------------------------------------------------------------------
def pyramid(levels):
    """Texels of all mip levels over the full level's (``sum 4^-l``)."""
    return sum(4.0 ** -lv for lv in range(levels))


def store_bytes(k, mode, hw, n_lights, levels):
    """Bytes per texel per view of ``k`` principal planes (all levels) and the table."""
    if k == 0:
        return 0.0
    plane = {"float": 4.0 * k, "q8": 1.0 * k, "q16_8": 1.0 * k + 1.0}[mode]
    cols = k if mode == "float" else k + 1
    table = 3 * n_lights * cols * (4.0 if mode == "float" else 2.0)
    return plane * pyramid(levels) + table / hw


# -- the study of one material ------------------------------------------------------------
def study(material, spp, ref_path, pwt_path, a):
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.plugins.mipmaps import max_levels
    t_start = time.perf_counter()
    out = {"material": material, "spp": spp, "input": os.path.relpath(ref_path, ROOT),
           "pwt": os.path.relpath(pwt_path, ROOT), "load_average_1min": os.getloadavg()[0]}
    log(f"{material}: today (pwt-eval, pwt BSDF load) ...")
    out["today"] = td = today(ref_path, pwt_path)
    log(f"{material}: file {td['file_bytes']} B, RMSE {td['file_rmse']:.5g}; render store "
        f"{td['bytes_per_texel_view']:.1f} B/texel/view ({td['planes_stored']} planes, "
        f"{td['mip_levels']} levels)")
    ref, f = open_btf(ref_path), open_btf(pwt_path)
    V, L, hw = f.n_views, f.n_lights, f.width * f.height
    levels = max_levels(f.height, f.width)
    n_values = V * L * hw * 3
    chunk = max(1, min(V, a.chunk_texels // hw))
    chunks = [list(range(s, min(V, s + chunk))) for s in range(0, V, chunk)]
    subs = {}
    for fr in SUB_FRACTIONS:
        cnt = min(SUB_CAP, int(round(fr * hw)))
        if cnt < hw:
            subs[f"{fr:g}"] = cnt
    acc = {"check_file": 0.0, "today_half": 0.0}
    acc.update({f"{mode}/{k}": 0.0 for mode in MODES for k in range(1, K_MAX + 1)})
    acc.update({f"{mode}/e{fr}": 0.0 for mode in MODES for fr in FRACTIONS})
    acc.update({f"sub{sk}/{mode}/{k}": 0.0 for sk in subs for mode in MODES
                for k in range(1, K_MAX + 1)})
    ks_energy = {fr: [] for fr in FRACTIONS}
    resid = [0.0] * (K_MAX + 1)                     # truncation energy (vs the file)
    conv = None
    for ci, views in enumerate(chunks):
        log(f"{material}: views {views[0]}..{views[-1]} ({ci + 1}/{len(chunks)})")
        X = decode(f, views)
        Q = light_matrices(f, views)
        Vc, m, _ = X.shape
        n = f.kind.n_funcs
        gt = ground_truth(ref, views)
        # checks: the file's values A X (float32) and today's store (half planes, half
        # tabulated functions) at the measured lights
        A = T32(F32(kron_opp(Q, Vc, L, n).array), shape=(Vc, 3 * L, m))
        acc["check_file"] += sse(A, X, None, gt)
        nb = f.kind.n_basis
        p = dr.arange(U32, Vc * L * n)
        Qh = dr.select(p % n >= nb, F32(F16(Q.array)), Q.array)
        Ah = T32(F32(kron_opp(T32(Qh, shape=Q.shape), Vc, L, n).array), shape=(Vc, 3 * L, m))
        acc["today_half"] += sse(Ah, T32(F32(F16(X.array)), shape=X.shape), None, gt)
        del A, Ah
        rep = represent(X, Q, K_MAX, a.iters)
        if ci == 0:
            # convergence of the orthogonal iteration: residual energy with 2 x the steps
            r2 = represent(X, Q, K_MAX, 2 * a.iters)
            # (the residual energy is |Y - W P|^2 of the chunk's views; as RMSE over
            # their values, relative to the file's RMSE vs the ground truth)
            conv = {"iters": a.iters, "views": len(views), "max_rel_change_residual": 0.0,
                    "max_change_rmse_over_file_rmse": 0.0}
            nv = len(views) * L * hw * 3
            for k in range(1, K_MAX + 1):
                e1 = sum(t - sum(lv[:k]) for lv, t in zip(rep["lam"], rep["trace"]))
                e2 = sum(t - sum(lv[:k]) for lv, t in zip(r2["lam"], r2["trace"]))
                if e2 > 1e-9 * sum(rep["trace"]):       # (not a view set of rank < k)
                    conv["max_rel_change_residual"] = max(conv["max_rel_change_residual"],
                                                          abs(e1 - e2) / e2)
                d = abs(math.sqrt(max(e1, 0.0) / nv) - math.sqrt(max(e2, 0.0) / nv))
                conv["max_change_rmse_over_file_rmse"] = max(
                    conv["max_change_rmse_over_file_rmse"], d / td["file_rmse"])
            del r2
        for k in range(K_MAX + 1):
            resid[k] += sum(t - sum(lv[:k]) for lv, t in zip(rep["lam"], rep["trace"]))
        kvs = {fr: k_from_energy(rep["lam"], rep["trace"], fr, K_MAX) for fr in FRACTIONS}
        for fr in FRACTIONS:
            ks_energy[fr] += kvs[fr]

        def score(r, prefix, energy):
            for mode, qm in MODES.items():
                quant = None if qm is None else quantise(r["P"], qm)
                Pt = T32(F32(r["P"].array), shape=r["P"].shape) if quant is None else quant[0]
                for k in range(1, K_MAX + 1):
                    Wt, bias = table_for(r["W"], [k] * Vc, quant)
                    acc[f"{prefix}{mode}/{k}"] += sse(Wt, Pt, bias, gt)
                if energy:
                    for fr in FRACTIONS:
                        Wt, bias = table_for(r["W"], kvs[fr], quant)
                        acc[f"{mode}/e{fr}"] += sse(Wt, Pt, bias, gt)
        score(rep, "", True)
        del rep
        for sk, cnt in subs.items():
            rs = represent(X, Q, K_MAX, a.iters, weyl_texels(hw, cnt))
            score(rs, f"sub{sk}/", False)
            del rs
        del X, Q, gt
    rmse = {key: math.sqrt(v / n_values) for key, v in acc.items()}
    frmse = td["file_rmse"]
    out["check"] = {"file_rmse_from_planes": rmse["check_file"],
                    "rel_diff_vs_pwt_eval": rmse["check_file"] / frmse - 1.0,
                    "eigen_convergence": conv}
    td["half_store_rmse"] = rmse["today_half"]
    td["half_store_ratio"] = rmse["today_half"] / frmse
    out["settings"] = {"views": V, "lights": L, "side": f.width, "texels": hw,
                       "n_funcs": f.kind.n_funcs,
                       "m": 3 * f.kind.n_funcs, "mip_levels_counted": levels,
                       "pyramid_factor": pyramid(levels), "chunk_views": chunk,
                       "eigen_iters": a.iters}
    out["truncation_rmse_vs_file"] = {str(k): math.sqrt(max(resid[k], 0.0) / n_values)
                                      for k in range(K_MAX + 1)}

    def curve(prefix):
        res = {}
        for mode in MODES:
            rows = []
            for k in range(1, K_MAX + 1):
                e = rmse[f"{prefix}{mode}/{k}"]
                rows.append({"k": k, "rmse": e, "ratio": e / frmse,
                             "bytes_per_texel_view": store_bytes(k, mode, hw, L, levels)})
            ok = [r for r in rows if r["ratio"] <= a.tolerance]
            fit = [r for r in rows if r["bytes_per_texel_view"] <= a.budget]
            best = ok[0] if ok else None
            res[mode] = {"curve": rows,
                         "smallest_k": best["k"] if best else None,
                         "smallest_k_bytes": best["bytes_per_texel_view"] if best else None,
                         "smallest_k_fits_budget": bool(best and
                                                        best["bytes_per_texel_view"] <= a.budget),
                         "smallest_k_listed": next((r["k"] for r in ok if r["k"] in KS), None),
                         "largest_k_in_budget": fit[-1]["k"] if fit else None,
                         "ratio_at_largest_k_in_budget": fit[-1]["ratio"] if fit else None}
        return res
    out["candidate"] = curve("")
    out["energy"] = {}
    for mode in MODES:
        rows = []
        for fr in FRACTIONS:
            kv = ks_energy[fr]
            e = rmse[f"{mode}/e{fr}"]
            b = sum(store_bytes(k, mode, hw, L, levels) for k in kv) / len(kv)
            rows.append({"fraction": fr, "mean_k": sum(kv) / len(kv), "min_k": min(kv),
                         "max_k": max(kv), "rmse": e, "ratio": e / frmse,
                         "mean_bytes_per_texel_view": b,
                         "bytes_at_max_k": store_bytes(max(kv), mode, hw, L, levels)})
        out["energy"][mode] = rows
    out["subsampled"] = {sk: {"texels": cnt, **curve(f"sub{sk}/")} for sk, cnt in subs.items()}
    log(f"{material}: timing ...")
    out["timing"] = timing(f, chunks, subs, a)
    out["study_s"] = time.perf_counter() - t_start
    c = out["candidate"]
    log(f"{material}: smallest k within {a.tolerance} x: "
        + ", ".join(f"{mode} {c[mode]['smallest_k']}" for mode in MODES)
        + f"; rep / decode {out['timing']['full_over_decode']:.2f}")
    return out


def timing(f, chunks, subs, a):
    """Seconds to decode every view's planes, and to compute the representation from the
    file (decode, light matrices, QR, Gram, eigenvectors, planes, 8-bit quantisation),
    best of ``a.repeat`` after the study's warm-up, with the stages of the best run."""
    hw = f.width * f.height

    def dec():
        for views in chunks:
            X = decode(f, views)
            dr.eval(X)
        dr.sync_thread()
        return {}

    def rep(texels):
        def run():
            st = {}

            def add(name, t):
                st[name] = st.get(name, 0.0) + t
            for views in chunks:
                t0 = time.perf_counter()
                X = decode(f, views)
                dr.sync_thread()
                t1 = time.perf_counter()
                Q = light_matrices(f, views)
                dr.eval(Q)
                add("decode", t1 - t0)
                add("light_matrices", time.perf_counter() - t1)
                r = represent(X, Q, K_MAX, a.iters, texels)
                for k, v in r["times"].items():
                    add(k, v)
                t2 = time.perf_counter()
                dr.eval(quantise(r["P"], "8")[0])
                dr.sync_thread()
                add("quantise", time.perf_counter() - t2)
            return st
        return run

    def best(fn):
        runs = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            st = fn()
            runs.append((time.perf_counter() - t0, st))
        t, st = min(runs, key=lambda x: x[0])
        return t, st, [x[0] for x in runs]
    t_dec, _, dec_all = best(dec)
    t_full, st_full, full_all = best(rep(None))
    out = {"decode_s": t_dec, "full_gram_s": t_full, "full_over_decode": t_full / t_dec,
           "full_stages_s": st_full, "all_runs": {"decode": dec_all, "full": full_all},
           "sub": {}}
    for sk, cnt in subs.items():
        t, st, ts = best(rep(weyl_texels(hw, cnt)))
        out["sub"][sk] = {"texels": cnt, "s": t, "over_decode": t / t_dec, "stages_s": st}
        out["all_runs"][f"sub{sk}"] = ts
    return out


# -- report -------------------------------------------------------------------------------
def fmt_k(c, budget):
    if c["smallest_k"] is None:
        return f"none <= {K_MAX}"
    fits = "yes" if c["smallest_k_fits_budget"] else "**no**"
    return f"{c['smallest_k']}: {c['smallest_k_bytes']:.1f} B ({fits})"


def _where(m):
    """``size^2, spp N`` of a material's run."""
    return f"{m['settings']['side']}^2, spp {m['spp']}"


def markdown(res):
    from tables import table_lines
    s = res["settings"]
    tol, bud = s["tolerance"], s["budget"]
    pyr = ", ".join(sorted({f"{m['settings']['pyramid_factor']:.3f} at {_where(m).split(',')[0]}"
                            for m in res["materials"]}))
    lines = [
        "# Render store study: principal planes (issue 27)",
        "",
        f"Measured by `bench/render_store_study.py` on {s['machine']} ({s['date']}): built-in "
        f"synthetic materials, {s['directions']} (81 views x 81 lights), ground truth from "
        f"`encoder.synth.generate` (spp as listed, depth {s['depth']}, seed {s['seed']}), "
        f"encoded by `encode_pwt` at its defaults (ratio {s['ratio']}).  RMSE against the "
        "ground truth over every view x measured light x texel x channel (as `pwt-eval`).  "
        "*today B* = the `pwt` BSDF's `texture_bytes()` / (texels x views) (half-float "
        "planes, all mip levels, tabulated functions), with the planes it stores.  "
        "*today half store* = RMSE of that store's half planes and half tabulated functions "
        "at the measured lights / the file's RMSE.  Candidate: k principal planes per view "
        "and a per-view table; bytes = bits/8 per plane x the mip pyramid "
        f"({pyr}) + 3L x (k + 1) half floats / texels (float32 planes: 4 B per plane and "
        f"3L x k float32).  *smallest k*: the smallest k (1 .. {K_MAX}) with RMSE <= {tol} x "
        f"the file's, its bytes, and whether they fit {bud:g} B; *largest k in budget*: the "
        f"largest k within {bud:g} B and its RMSE ratio.  Time: computing the representation "
        "from the file (decode included; k = 16, 8-bit) over decoding every view's planes, "
        f"same run, best of {s['repeat']}, full Gram / Gram of a 1/4 Weyl subsample of the "
        "texels.",
        "",
    ]
    cols = ["material", "size, spp", "file RMSE", "today B/texel/view (planes)",
            "today half store", "float: smallest k", "8-bit: smallest k",
            "16+8-bit: smallest k", "8-bit: largest k in budget, ratio",
            "16+8-bit: largest k in budget, ratio", "time rep / decode: full (1/4 Gram)"]
    rows = []
    for m in res["materials"]:
        td, c = m["today"], m["candidate"]
        sub = m["timing"]["sub"].get("0.25")
        cells = []
        for mode in ("q8", "q16_8"):
            lk = c[mode]
            cells.append(f"{lk['largest_k_in_budget']}: {lk['ratio_at_largest_k_in_budget']:.3f}"
                         if lk["largest_k_in_budget"] else "-")
        rows.append([m["material"], _where(m), f"{td['file_rmse']:.5f}",
                     f"{td['bytes_per_texel_view']:.1f} ({td['planes_stored']})",
                     f"{td['half_store_ratio']:.4f}",
                     fmt_k(c["float"], bud), fmt_k(c["q8"], bud), fmt_k(c["q16_8"], bud),
                     *cells,
                     f"{m['timing']['full_over_decode']:.2f}"
                     + (f" ({sub['over_decode']:.2f})" if sub else "")])
    lines += table_lines(cols, rows)
    lines += ["", "## RMSE ratio to the file's, and B/texel/view, per k", "",
              "Last row per material: the rank-k truncation alone, RMSE of W P against the "
              "file's own values (not the ground truth) / the file's RMSE against the ground "
              "truth: what the candidate loses of what the file holds.", ""]
    cols = ["material", "size, spp", "planes"] + [f"k = {k}" for k in KS]
    rows = []
    for m in res["materials"]:
        for mode in MODES:
            cur = {r["k"]: r for r in m["candidate"][mode]["curve"]}
            rows.append([m["material"], _where(m), MODE_LABEL[mode]]
                        + [f"{cur[k]['ratio']:.3f} / {cur[k]['bytes_per_texel_view']:.1f} B"
                           for k in KS])
        tr = m["truncation_rmse_vs_file"]
        rows.append([m["material"], _where(m), "rank-k vs the file (float)"]
                    + [f"{tr[str(k)] / m['today']['file_rmse']:.3f}" for k in KS])
    lines += table_lines(cols, rows)
    lines += ["", "## k per view by energy fraction (8-bit planes)", "",
              "k_v = the smallest k whose eigenvalues hold the fraction of the view's energy "
              f"(|Y|^2 at the measured lights, capped at {K_MAX}); bytes = mean over views "
              "(a store with each view's own k; a fixed-width store pays the max k).", ""]
    cols = ["material", "size, spp"] + [f"{fr}: mean k (max), ratio, mean B"
                                        for fr in s["fractions"]]
    rows = []
    for m in res["materials"]:
        rows.append([m["material"], _where(m)]
                    + [f"{r['mean_k']:.1f} ({r['max_k']}), {r['ratio']:.3f}, "
                       f"{r['mean_bytes_per_texel_view']:.1f} B" for r in m["energy"]["q8"]])
    lines += table_lines(cols, rows)
    lines += ["", "## Rotation from a subsampled Gram (8-bit planes; error on all texels)", ""]
    cols = ["material", "size, spp", "Gram texels"] + [f"k = {k}" for k in KS] + \
        ["smallest k", "time rep / decode"]
    rows = []
    for m in res["materials"]:
        cur = {r["k"]: r for r in m["candidate"]["q8"]["curve"]}
        rows.append([m["material"], _where(m), f"all {m['settings']['texels']}"]
                    + [f"{cur[k]['ratio']:.3f}" for k in KS]
                    + [m["candidate"]["q8"]["smallest_k"] or "-",
                       f"{m['timing']['full_over_decode']:.2f}"])
        for sk, sub in m["subsampled"].items():
            cur = {r["k"]: r for r in sub["q8"]["curve"]}
            rows.append([m["material"], _where(m), sub["texels"]]
                        + [f"{cur[k]['ratio']:.3f}" for k in KS]
                        + [sub["q8"]["smallest_k"] or "-",
                           f"{m['timing']['sub'][sk]['over_decode']:.2f}"])
    lines += table_lines(cols, rows)
    lines += ["", "## Checks and times", "",
              "A X: the file's values recomputed from its planes and light matrices (the "
              "layout check).  Eigenvectors: orthogonal iteration "
              f"({s['eigen_iters']} steps) against twice as many on the first chunk of views.  "
              "Stages of the full-Gram run, seconds: decode, light matrices, QR of the light "
              "matrices, Gram, eigenvectors, planes and table, 8-bit quantisation.", ""]
    cols = ["material", "size, spp", "A X vs pwt-eval RMSE (rel. diff)",
            "eigenvectors: residual energy change with 2x steps (as RMSE / file RMSE)",
            "decode s", "rep s: full Gram", "rep s: subsampled (texels: s)",
            "stages (full Gram)", "load avg"]
    rows = []
    for m in res["materials"]:
        t, cv = m["timing"], m["check"]["eigen_convergence"]
        st = t["full_stages_s"]
        rows.append([m["material"], _where(m), f"{m['check']['rel_diff_vs_pwt_eval']:.1e}",
                     f"{cv['max_rel_change_residual']:.1e} "
                     f"({cv['max_change_rmse_over_file_rmse']:.1e})",
                     f"{t['decode_s']:.2f}", f"{t['full_gram_s']:.2f}",
                     ", ".join(f"{v['texels']}: {v['s']:.2f}" for v in t["sub"].values()),
                     " / ".join(f"{st.get(k, 0.0):.2f}" for k in
                                ("decode", "light_matrices", "qr", "gram", "eigen", "planes",
                                 "quantise")),
                     f"{m['load_average_1min']:.1f}"])
    lines += table_lines(cols, rows)
    lines += ["", "Not measured: the coarse mip levels (counted in the bytes only), lookups "
              "between measured lights and views, render images."]
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, nargs="+", default=[32],
                   help="texels per side (several: one run each; default 32)")
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=MATERIALS)
    p.add_argument("--spp", type=int, nargs="+", default=[SPP],
                   help="paths per texel of the ground truth (several: one run each; "
                        "default 1)")
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"),
                   help="cache folder of the generated BTFs and their encodes")
    p.add_argument("--out", default=os.path.join(HERE, "results", "render_store_study.json"))
    p.add_argument("--tolerance", type=float, default=1.10,
                   help="RMSE allowed, x the file's (default 1.10)")
    p.add_argument("--budget", type=float, default=16.0,
                   help="bytes per texel per view (default 16)")
    p.add_argument("--iters", type=int, default=20,
                   help="orthogonal-iteration steps of the eigenvectors (default 20)")
    p.add_argument("--repeat", type=int, default=2, help="timing repeats (best of)")
    p.add_argument("--append", action="store_true",
                   help="add to --out's earlier results (replacing the same material, size "
                        "and spp) instead of overwriting them")
    p.add_argument("--chunk-texels", type=int, default=1 << 17,
                   help="views per chunk x texels (memory bound; default 131072)")
    a = p.parse_args(argv)
    os.environ.setdefault("PWT_QUIET", "1")
    t0 = time.perf_counter()
    res = {"settings": {"sizes": a.size, "directions": DIRECTIONS, "spp": a.spp, "depth": DEPTH,
                        "seed": SEED, "ratio": RATIO, "tolerance": a.tolerance,
                        "budget": a.budget, "k_max": K_MAX, "fractions": list(FRACTIONS),
                        "sub_fractions": list(SUB_FRACTIONS), "sub_cap": SUB_CAP,
                        "eigen_iters": a.iters, "repeat": a.repeat,
                        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, "
                                   f"Dr.Jit {dr.__version__}, backend {C.backend_name}",
                        "date": time.strftime("%Y-%m-%d")},
           "materials": []}
    try:
        for size in a.size:
            for spp in a.spp:
                for mat in a.materials:
                    ref = dataset(a.data, mat, size, spp)
                    res["materials"].append(study(mat, spp, ref, encoded(ref), a))
    except BTFError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res["total_s"] = time.perf_counter() - t0
    if a.append and os.path.exists(a.out):
        # keep the earlier runs of other (material, size, spp) (e.g. a --size 64 run
        # added to a --size 32 one), in the order size, spp, material
        import json
        with open(a.out) as fh:
            old = json.load(fh)
        key = (lambda m: (m["settings"]["side"], m["spp"], MATERIALS.index(m["material"])))
        new = {key(m) for m in res["materials"]}
        res["materials"] = sorted([m for m in old["materials"] if key(m) not in new]
                                  + res["materials"], key=key)
        st = res["settings"]
        st["sizes"] = sorted({m["settings"]["side"] for m in res["materials"]})
        st["spp"] = sorted({m["spp"] for m in res["materials"]})
        res["runs"] = old.get("runs", [old["settings"]]) + [dict(st, total_s=res["total_s"])]
    from tables import write_report
    write_report(a.out, res, markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
