"""Where the project's array computations run.

Encoding, decoding and format conversion compute with Dr.Jit arrays of one
backend, chosen once at import:

* ``drjit.llvm`` when Dr.Jit finds libLLVM >= 16 (vectorised, multi-threaded);
* otherwise ``drjit.scalar`` (correct but slow; ``make`` prints how to install
  LLVM).

Set ``PWT_COMPUTE=scalar`` to force the scalar backend.  Mitsuba render
variants are chosen separately (see :func:`pwt_mitsuba.variants.default_variant`).

The module exposes the backend's types (``Float``, ``UInt32``, ``Int32``,
``TensorXf``, ``TensorXu``) and the conversions used at I/O boundaries, where a
library (OpenEXR, zlib, numpy-based decoders) forces host buffers on us.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> t = C.zeros((2, 3))
>>> t.shape
(2, 3)
"""

from __future__ import annotations

import os

import drjit as dr

__all__ = [
    "backend_name", "Float", "UInt32", "Int32", "TensorXf", "TensorXu", "Float64", "TensorXf64",
    "from_numpy", "to_numpy", "zeros", "full", "tensor", "all_finite",
]


def _choose():
    want = os.environ.get("PWT_COMPUTE", "").strip().lower()
    if want != "scalar" and dr.has_backend(dr.JitBackend.LLVM):
        import drjit.llvm as mod
        return "llvm", mod
    import drjit.scalar as mod
    return "scalar", mod


backend_name, _mod = _choose()

Float = _mod.Float if backend_name != "scalar" else _mod.ArrayXf
UInt32 = _mod.UInt32 if backend_name != "scalar" else _mod.ArrayXu
Int32 = _mod.Int32 if backend_name != "scalar" else _mod.ArrayXi
TensorXf = _mod.TensorXf
TensorXu = _mod.TensorXu
Float64 = _mod.Float64 if backend_name != "scalar" else _mod.ArrayXf64
TensorXf64 = _mod.TensorXf64


def from_numpy(array) -> TensorXf:
    """Host array (any float dtype) -> float32 tensor of the compute backend."""
    import numpy as np
    return TensorXf(np.ascontiguousarray(array, dtype=np.float32))


def to_numpy(t, dtype="float32"):
    """Tensor of the compute backend -> contiguous host array (I/O boundary)."""
    import numpy as np
    return np.ascontiguousarray(np.asarray(t), dtype=dtype)


def zeros(shape) -> TensorXf:
    """A float32 tensor of zeros."""
    return dr.zeros(TensorXf, shape)


def full(shape, value: float) -> TensorXf:
    """A float32 tensor filled with ``value``."""
    return dr.full(TensorXf, value, shape)


def tensor(values, shape) -> TensorXf:
    """Build a tensor from a flat Python sequence and a shape."""
    return TensorXf(Float(values), shape=tuple(shape))


def all_finite(t) -> bool:
    """True when every element of tensor ``t`` is finite."""
    if dr.width(t.array) == 0:
        return True
    return bool(dr.all(dr.isfinite(t.array), axis=None))
