"""Per-view PCA baseline (Sattler, Sarlette, Klein 2003 style) -> ``.pwt``.

Per view, the light images (rows of the ``n_lights x (texels * 3)`` matrix)
are approximated by their mean plus ``K`` eigen-images with ``K`` weights per
light.  The eigen-images are the top eigenvectors of the small
``n_lights x n_lights`` Gram matrix of the centred data (one ``dr.matmul``),
found by subspace iteration whose tiny Rayleigh-Ritz problems go to
:func:`pwt_mitsuba.linalg.eigh`.  Images are stored as bytes with a float scale
and bias each, weights as float32 (exact weights are refitted to the
quantised images).  Unmeasured lights interpolate the weights barycentrically
over the Delaunay triangulation of the measured lights (see
:meth:`pwt_mitsuba.pwtfile.PWTBTF.eval_view`).

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((15, 4, 4, 3), 0.5), d, d, 4, 4)
>>> r = encode_pca(b, os.path.join(tempfile.mkdtemp(), "x.pwt"), components=2, progress=False)
>>> r["kind"], r["components"]
('pca', 2)
"""

from __future__ import annotations

import math
import os

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import linalg
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.container import view_bytes
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.kinds import PCAKind, pca_block, pca_header
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.pwtfile import write_pwt
from pwt_mitsuba.sampling import light_table

from .ptm import ptm_rgb_bytes

__all__ = ["encode_pca", "pca_view_block", "pca_bytes", "top_eigvecs"]


def pca_bytes(btf: BTF, components: int) -> int:
    """Payload size of a K-component per-view PCA (without the file header): per view,
    its block and view table entry."""
    block = PCAKind.block_bytes(components, btf.n_lights, btf.width * btf.height)
    return btf.n_views * view_bytes(block)


def top_eigvecs(G, n, k, iters=12, start=None):
    """Top-``k`` eigenvectors of the symmetric ``n x n`` tensor ``G`` (a light Gram matrix).

    Subspace iteration with a block of ``k + 4`` vectors: the products run as
    ``dr.matmul`` on the compute backend, the orthonormalisation and the final
    Rayleigh-Ritz step (:func:`pwt_mitsuba.linalg.eigh`) on the host in double
    precision.  ``start`` (a previous result's columns, e.g. of a neighbouring
    view) seeds the block.  Returns ``(vectors, values)``: ``vectors`` is a list
    of ``n`` rows of ``k`` entries (orthonormal columns, by decreasing
    eigenvalue), ``values`` the ``k`` Ritz values.
    """
    m = min(n, k + 4)
    # deterministic start: smooth functions of the light index (after any given columns)
    cols = [list(c) for c in (start or ())][:m]
    j = 0
    while len(cols) < m:
        cols.append([math.cos(math.pi * (i + 0.5) * j / n) for i in range(n)])
        j += 1
    cols = linalg.orthonormalize(cols)

    def product(cs):
        Vt = C.tensor([x for c in cs for x in c], (len(cs), n))
        Y = dr.matmul(Vt, G)                         # rows: (G v)^T, G symmetric
        h = C.to_numpy(Y.array, "float64").tolist()
        return [h[r * n:(r + 1) * n] for r in range(len(cs))]

    for _ in range(iters):
        cols = linalg.orthonormalize(product(cols))
    cols = [c for c in cols if any(c)]
    if not cols:                                     # G = 0 (e.g. constant data, centred)
        return [[0.0] * k for _ in range(n)], [0.0] * k
    GV = product(cols)
    Bm = linalg.matmul(cols, linalg.transpose(GV))
    w, Z = linalg.eigh(Bm)                           # descending
    X = linalg.matmul(linalg.transpose(cols), Z)
    kk = min(k, len(cols))
    pad = [0.0] * (k - kk)                           # rank-deficient G: zero columns
    return [r[:kk] + pad for r in X], list(w[:kk]) + pad


def pca_view_block(view, components: int) -> bytes:
    """Encode one view [L, H, W, 3] as a PCA block with ``components`` eigen-images."""
    L = view.shape[0]
    n = dr.width(view.array) // L
    k = int(components)
    if not 0 <= k <= L:
        raise BTFError(None, f"{k} PCA components for {L} lights")
    Y = C.TensorXf(view.array, shape=(L, n))
    ones = C.TensorXf(dr.full(C.Float, 1.0 / L, L), shape=(1, L))
    mean = dr.matmul(ones, Y)                                          # [1, n]
    idx = dr.arange(C.UInt32, L * n) % n
    Yc = C.TensorXf(view.array - dr.gather(C.Float, mean.array, idx), shape=(L, n))
    images = [mean.array]
    if k:
        G = dr.matmul(Yc, Yc, Bt=True)                                 # [L, L]
        dr.eval(G)
        V, _ = top_eigvecs(G, L, k)                                    # L x k
        Vt = C.tensor([x for r in linalg.transpose(V) for x in r], (k, L))
        E = dr.matmul(Vt, Yc)                                          # [k, n] eigen-images
        images.append(E.array)
    img = dr.concat(images) if len(images) > 1 else images[0]
    lo = dr.block_reduce(dr.ReduceOp.Min, img, n)
    hi = dr.block_reduce(dr.ReduceOp.Max, img, n)
    dr.eval(lo, hi)
    lo_h, hi_h = C.to_numpy(lo, "float64").tolist(), C.to_numpy(hi, "float64").tolist()
    scales = [(b - a) / 255.0 if b > a else 1e-30 for a, b in zip(lo_h, hi_h)]
    biases = lo_h
    j = dr.arange(C.UInt32, (k + 1) * n) // n
    sc = dr.gather(C.Float, C.Float(scales), j)
    bi = dr.gather(C.Float, C.Float(biases), j)
    q = dr.clip(dr.round((img - bi) / sc), 0.0, 255.0)
    weights = []
    if k:
        # refit the weights to the quantised images (least squares, K x K normal equations)
        deq = q * sc + bi
        mq = C.TensorXf(dr.gather(C.Float, deq, dr.arange(C.UInt32, n)), shape=(1, n))
        Eq = C.TensorXf(dr.gather(C.Float, deq, n + dr.arange(C.UInt32, k * n)), shape=(k, n))
        R = C.TensorXf(view.array - dr.gather(C.Float, mq.array, idx), shape=(L, n))
        EE = C.to_numpy(dr.matmul(Eq, Eq, Bt=True).array, "float64").tolist()
        RE = C.to_numpy(dr.matmul(R, Eq, Bt=True).array, "float64").tolist()
        Pinv = linalg.pinv([EE[a * k:(a + 1) * k] for a in range(k)], rcond=1e-12)
        for li in range(L):
            row = RE[li * k:(li + 1) * k]
            weights += [math.fsum(Pinv[a][b] * row[b] for b in range(k)) for a in range(k)]
    return pca_block(scales, biases, weights, C.to_numpy(q, "uint8").tobytes())


def encode_pca(btf: BTF, path, *, components=4, progress=True, inputs=()) -> dict:
    """Encode ``btf`` as a per-view PCA with ``components`` eigen-images per view."""
    k = int(components)
    if not 0 <= k <= btf.n_lights:
        raise BTFError(path, f"--components {k} must lie in [0, {btf.n_lights}]")
    hdr = pca_header(name=btf.name, width=btf.width, height=btf.height,
                     view_dirs=btf.view_dirs, light_dirs=btf.light_dirs, components=k,
                     cosine_included=btf.cosine_included, meta=dict(btf.meta, encoder="pca"),
                     sampling=light_table(btf, progress=progress))
    prog = Progress(btf.n_views, "pwt-encode: pca", enabled=progress)

    def blocks():
        for i in range(btf.n_views):
            b = pca_view_block(btf.view(i), k)
            prog.update()
            yield b

    size = write_pwt(path, hdr, blocks(), inputs=[btf.path, *inputs])
    return {"path": os.fspath(path), "kind": "pca", "components": k, "bytes": size,
            "ptm_rgb_bytes": ptm_rgb_bytes(btf)}
