"""Writing UBO2014 DFMF files: :func:`write_dfmf` (truncated SVD) and :func:`dfmf_bytes`.

The reader is :mod:`pwt_mitsuba.formats.ubo2014`, which re-exports both functions
(import them from there); the colour models and layout constants both use are in
:mod:`pwt_mitsuba.formats.ubo2014_header`.  :func:`write_dfmf` produces
``!DFMF08FCR`` files (meta block version 4 with the cosine flag, colour model 0 or 1,
half or float scalars) from a truncated SVD with ``components`` terms per channel,
computed by randomized subspace iteration that streams the source BTF view by view;
the byte layout is described in ``docs/formats-ubo2014.md``.
"""

from __future__ import annotations

import math
import os
import struct

import drjit as dr

from .. import compute as C
from .. import linalg
from ..atomic import atomic_output
from ..btf import BTF
from ..errors import BTFError
from ..progress import Progress
from .ubo2014_header import DTYPE_SIZES, HALF_MAX, SCALARS, SIGNATURE_DFMF, YUV_TO_RGB

__all__ = ["write_dfmf", "dfmf_bytes", "dfmf_header_bytes", "RGB_TO_YUV"]


def _inv3(m):
    (a, b, c), (d, e, f), (g, h, i) = m
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return ((( e * i - f * h) / det, -(b * i - c * h) / det, (b * f - c * e) / det),
            (-(d * i - f * g) / det, (a * i - c * g) / det, -(a * f - c * d) / det),
            (( d * h - e * g) / det, -(a * h - b * g) / det, (a * e - b * d) / det))


#: [Y, U, V] = RGB_TO_YUV . [R, G, B]: the exact inverse of :data:`YUV_TO_RGB`.
RGB_TO_YUV = _inv3(YUV_TO_RGB)

_T64 = dr.float64_array_t(C.TensorXf)
_F64 = dr.float64_array_t(C.Float)


def _small_to_lists(t):
    """A [b, k, k] tensor -> list of b list-of-rows matrices (Python floats)."""
    b, r, c = t.shape
    flat = list(t.array)
    return [[flat[(i * r + j) * c:(i * r + j + 1) * c] for j in range(r)] for i in range(b)]


def _lists_to_t64(mats):
    b, r, c = len(mats), len(mats[0]), len(mats[0][0])
    flat = [x for m in mats for row in m for x in row]
    return _T64(_F64(flat), shape=(b, r, c))


def _orthonormalize(y):
    """Orthonormal columns spanning those of each ``y[b]`` ([b, n, k] float32).

    Cholesky-QR done twice in float64: Gram matrix by ``dr.matmul``, its
    eigen-decomposition by :func:`pwt_mitsuba.linalg.eigh`.  Directions whose
    Gram eigenvalue is below 1e-13 of the largest (numerically absent) become
    zero columns.
    """
    q = _T64(y)
    for _ in range(2):
        g = dr.matmul(q, q, At=True)  # [b, k, k]
        dr.eval(g)
        ts = []
        for gm in _small_to_lists(g):
            w, v = linalg.eigh(gm)
            top = max(w[0], 0.0)
            scale = [1.0 / math.sqrt(x) if x > 1e-13 * top and x > 0 else 0.0 for x in w]
            ts.append([[v[r][j] * scale[j] for j in range(len(w))] for r in range(len(w))])
        q = dr.matmul(q, _lists_to_t64(ts))
        dr.eval(q)
    return C.TensorXf(q)


class _Channels:
    """Streams a BTF view by view as the [3, nL, W*H] decorrelated channel matrix."""

    def __init__(self, btf, model, progress, passes):
        self.btf, self.passes, self.progress = btf, passes, progress
        self.nl, self.n = btf.n_lights, btf.width * btf.height
        self.pass_no = 0
        self.to_yuv = None
        if model == 1:
            self.to_yuv = C.tensor([x for r in RGB_TO_YUV for x in r], (3, 3))

    def views(self):
        """Yield (v, A_v) for every view, A_v of shape [3, nL, W*H]."""
        self.pass_no += 1
        nl, n = self.nl, self.n
        for v in range(self.btf.n_views):
            t = self.btf.view(v)
            a = dr.transpose(dr.reshape(C.TensorXf, t, (nl * n, 3)))  # [3, nl*n]
            if self.to_yuv is not None:
                a = dr.matmul(self.to_yuv, a)
            yield v, dr.reshape(C.TensorXf, a, (3, nl, n))
            if isinstance(self.progress, Progress):
                self.progress.update(note=f"pass {self.pass_no}/{self.passes}")
            elif self.progress is not None:
                self.progress()


def _randomized_svd(chan, k_max, oversample, power_iterations, seed):
    """Truncated SVD of the three channel matrices (rows nL*nV, cols W*H).

    Returns (U [3, rows, k], SxV [3, cols, k], S as 3 lists), k = k_max, by
    randomized subspace iteration: Y = A Omega, ``power_iterations`` times
    Q <- orth(A orth(A^T Q)), then Z = A^T Q and the eigen-decomposition of
    the small Gram matrix Z^T Z (= B B^T for B = Q^T A).
    """
    btf = chan.btf
    nl, n, nv = chan.nl, chan.n, btf.n_views
    m = nl * nv
    kp = min(k_max + oversample, m, n)
    omega = dr.rng(seed=seed).normal(C.TensorXf, (n, kp))

    def apply_a(x):  # x: [n, kp] or [3, n, kp] -> orth(A x): [3, m, kp]
        blocks = []
        for v, a in chan.views():
            b = dr.matmul(a, x)  # [3, nl, kp]
            dr.eval(b)
            blocks.append(b)
        return _orthonormalize(dr.concat(blocks, axis=1))

    def apply_at(q):  # q: [3, m, kp] -> A^T q: [3, n, kp]
        z = None
        for v, a in chan.views():
            qv = q[:, v * nl:(v + 1) * nl, :]
            p = dr.matmul(a, qv, At=True)
            z = p if z is None else z + p
            dr.eval(z)
        return z

    q = apply_a(omega)
    for _ in range(power_iterations):
        q = apply_a(_orthonormalize(apply_at(q)))
    z = apply_at(q)  # = B^T, [3, n, kp]
    z64 = _T64(z)
    g = dr.matmul(z64, z64, At=True)
    dr.eval(g)
    ws, sv = [], []
    for gm in _small_to_lists(g):
        w, vecs = linalg.eigh(gm)
        ws.append([row[:k_max] for row in vecs])
        sv.append([math.sqrt(max(x, 0.0)) for x in w[:k_max]])
    w = C.TensorXf(_lists_to_t64(ws))  # [3, kp, k]
    u = dr.matmul(q, w)
    sxv = dr.matmul(z, w)
    dr.eval(u, sxv)
    return u, sxv, sv


def _parse_model(color_model, path):
    names = {"rgb": 0, "yuv": 1}
    m = names.get(color_model.lower()) if isinstance(color_model, str) else color_model
    if m not in (0, 1):
        raise BTFError(path, f"the DFMF writer takes color_model 0 ('rgb') or 1 ('yuv'), "
                             f"not {color_model!r}")
    return int(m)


def _fixed(s: str, n: int = 80) -> bytes:
    b = str(s).encode("latin-1", "replace")[:n - 1]
    return b + b"\0" * (n - len(b))


def dfmf_header_bytes(btf, model, k_list) -> bytes:
    """Signature, meta block (version 4), directions, size, rotations, DFMF fields."""
    meta = btf.meta or {}
    names = ["R", "G", "B"] if model == 0 else ["Y", "U", "V"]
    body = struct.pack("<I", 4)
    body += _fixed(meta.get("measurement_setup", "pwt-mitsuba"))
    body += _fixed(meta.get("image_sensor", ""))
    body += _fixed(meta.get("light_source", ""))
    try:
        ppmm = float(meta.get("ppmm", 0.0) or 0.0)
    except (TypeError, ValueError):
        ppmm = 0.0
    body += struct.pack("<f3f", ppmm if math.isfinite(ppmm) else 0.0, 1.0, 1.0, 1.0)
    body += struct.pack("<I", 1 if btf.cosine_included else 0)
    body += struct.pack("<I", 0)  # no XML
    body += struct.pack("<I", 3)
    for nm in names:
        body += struct.pack("<I", len(nm)) + nm.encode("ascii")
    out = [SIGNATURE_DFMF, struct.pack("<I", 4 + len(body)), body]
    lights = b"".join(struct.pack("<ff", math.radians(t), math.radians(p))
                      for t, p in zip(btf.light_dirs.theta, btf.light_dirs.phi))
    out.append(struct.pack("<I", btf.n_views))
    for t, p in zip(btf.view_dirs.theta, btf.view_dirs.phi):
        out.append(struct.pack("<ffI", math.radians(t), math.radians(p), btf.n_lights))
        out.append(lights)
    out.append(struct.pack("<III", btf.width, btf.height, 0))  # no rotations
    out.append(struct.pack("<Ii3f9f", max(k_list), model, 0.0, 0.0, 0.0,
                           1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
    return b"".join(out)


def dfmf_bytes(n_views: int, n_lights: int, width: int, height: int, components,
               dtype: str = "float16", color_model=1) -> int:
    """Exact size in bytes of the file :func:`write_dfmf` writes for these sizes.

    ``components`` is K (an int, or 3 ints, one per channel), clipped like
    :func:`write_dfmf` to min(n_views * n_lights, width * height).  The size is
    the header plus, per channel, 1 + 3 * 4 bytes and (K + rows * K + cols * K)
    scalars (rows = n_views * n_lights, cols = width * height).

    >>> dfmf_bytes(2, 3, 4, 4, 2) - dfmf_bytes(2, 3, 4, 4, 1) == 3 * (1 + 2 * 3 + 4 * 4) * 2
    True
    """
    from types import SimpleNamespace
    if dtype not in DTYPE_SIZES:
        raise BTFError(None, f"unsupported dtype {dtype!r}; use float16, float32 or float64")
    model = _parse_model(color_model, None)
    ks = [components] * 3 if isinstance(components, int) else list(components)
    if len(ks) != 3 or any(not isinstance(k, int) or k < 1 for k in ks):
        raise BTFError(None, f"components must be a positive integer or 3 of them, "
                             f"not {components!r}")
    rows, cols = int(n_lights) * int(n_views), int(width) * int(height)
    ks = [min(k, rows, cols) for k in ks]
    dirs = lambda n: SimpleNamespace(theta=[0.0] * n, phi=[0.0] * n)  # noqa: E731
    shape = SimpleNamespace(meta=None, cosine_included=False, n_views=int(n_views),
                            n_lights=int(n_lights), width=int(width), height=int(height),
                            view_dirs=dirs(int(n_views)), light_dirs=dirs(int(n_lights)))
    ss = DTYPE_SIZES[dtype]
    return len(dfmf_header_bytes(shape, model, ks)) + sum(1 + 4 * 3 + (k + rows * k + cols * k) * ss
                                                      for k in ks)


def write_dfmf(btf: BTF, path, *, components=16, color_model=1, dtype: str = "float16",
               power_iterations: int = 2, oversample: int = 8, seed: int = 0,
               progress=None, inputs=()) -> None:
    """Write ``btf`` as a UBO2014 DFMF file (``!DFMF08FCR``) by truncated SVD.

    Parameters
    ----------
    btf : BTF
        Source, read view by view ``2 + 2 * power_iterations`` times.
    path : str
        Output ``.btf`` file, written under a temporary name and renamed at the end.
    components : int or sequence of 3 ints
        K, the number of SVD terms per channel (clipped to the matrix rank bound
        min(nL * nV, W * H)).  A sequence gives K per channel (e.g. fewer for chroma).
    color_model : {1 or "yuv", 0 or "rgb"}
        Decorrelation before factorising: btflib's YUV (model 1) or plain RGB (0).
    dtype : {"float16", "float32", "float64"}
        Stored scalars (IEEE half by default, as UBO2014's own files).
    power_iterations, oversample, seed : int
        Randomized subspace iteration: ``oversample`` extra probe vectors,
        ``power_iterations`` refinement steps, random seed of the probes.
    progress : callable, Progress, False or None
        Called once per view of each of the P passes.  A
        :class:`~pwt_mitsuba.progress.Progress` gets its total set to P * n_views
        and a ``pass i/P`` note.  None shows a progress line; False shows nothing.
    """
    path = os.fspath(path)
    model = _parse_model(color_model, path)
    if dtype not in DTYPE_SIZES:
        raise BTFError(path, f"unsupported dtype {dtype!r}; use float16, float32 or float64")
    if isinstance(components, str):  # command-line form "16" or "16,8,8"
        try:
            components = [int(x) for x in components.split(",")]
        except ValueError:
            raise BTFError(path, f"components must be integers, not {components!r}") from None
        components = components[0] if len(components) == 1 else components
    ks = [components] * 3 if isinstance(components, int) else list(components)
    if len(ks) != 3 or any(not isinstance(k, int) or k < 1 for k in ks):
        raise BTFError(path, f"components must be a positive integer or 3 of them, "
                             f"not {components!r}")
    if int(power_iterations) < 0 or int(oversample) < 0:
        raise BTFError(path, "power_iterations and oversample must be >= 0")
    rows, cols = btf.n_lights * btf.n_views, btf.width * btf.height
    ks = [min(k, rows, cols) for k in ks]
    passes = 2 + 2 * int(power_iterations)
    if progress is None:
        progress = Progress(passes * btf.n_views, f"DFMF {os.path.basename(path)}")
    elif progress is False:
        progress = None
    elif hasattr(progress, "total"):
        progress.total = passes * btf.n_views
    src = [btf.path] + list(inputs)
    import numpy as np
    np_dtype = SCALARS[DTYPE_SIZES[dtype]]
    with atomic_output(path, inputs=src) as tmp:
        chan = _Channels(btf, model, progress, passes)
        u, sxv, sv = _randomized_svd(chan, max(ks), int(oversample), int(power_iterations),
                                     int(seed))
        u_np, v_np = C.to_numpy(u), C.to_numpy(sxv)  # I/O boundary: file bytes
        for name, a in (("U", u_np), ("SxV", v_np)):
            if dtype == "float16":
                big = float(np.max(np.abs(a))) if a.size else 0.0
                if big > HALF_MAX:
                    raise BTFError(path, f"the {name} factor reaches {big:g}, beyond float16 "
                                         f"range; write with dtype='float32'")
        with open(tmp, "wb") as f:
            f.write(dfmf_header_bytes(btf, model, ks))
            for c in range(3):
                k = ks[c]
                f.write(struct.pack("<BIII", DTYPE_SIZES[dtype], k, rows, cols))
                f.write(np.asarray(sv[c][:k], dtype=np_dtype).tobytes())
                f.write(u_np[c, :, :k].astype(np_dtype).tobytes())
                f.write(v_np[c, :, :k].astype(np_dtype).tobytes())
