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
    "from_numpy", "to_numpy", "zeros", "full", "tensor", "all_finite", "block_sum",
    "ordered_sum", "ORDERED_BLOCK",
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


# -- sums whose bits depend on the data only -------------------------------------------------
#: blocks of at most this many elements are summed by one thread of Dr.Jit's LLVM block
#: reduction, whatever the thread count (measured: blocks of 4096 x 1-300 blocks at 1-16
#: threads give the same bits; blocks of 65536 and more, few of them, do not)
ORDERED_BLOCK = 4096


def block_sum(x, block: int):
    """Sums of the consecutive blocks of ``block`` elements of the flat array ``x``, whose
    bits are a function of ``x`` and ``block`` only.

    ``dr.block_sum`` does not promise that: in symbolic mode (its default for an
    unevaluated input of more than 1 GiB) it adds by atomics in the order the threads
    run, and in evaluated mode it splits a few large blocks between the threads, so the
    rounding follows the thread count.  Here a block of more than :data:`ORDERED_BLOCK`
    elements is summed in pieces of that size (zero-padded), then the pieces' sums the
    same way, each level by the evaluated reduction.  ``scatter_add`` of floats into few
    bins varies from run to run for the same reason (atomics) and is never used for
    anything that reaches a file.

    >>> [float(v) for v in block_sum(Float([1, 2, 3, 4, 5, 6]), 3)]
    [6.0, 15.0]
    """
    block = int(block)
    n = dr.width(x)
    if block <= 0 or n % block:
        raise ValueError(f"block_sum: {n} elements are not whole blocks of {block}")
    if backend_name == "scalar":
        return dr.block_sum(x, block)
    if block <= ORDERED_BLOCK or n == 0:
        return dr.block_sum(x, block, mode="evaluated")
    pieces = -(-block // ORDERED_BLOCK)
    padded = pieces * ORDERED_BLOCK
    dr.eval(x)
    j = dr.arange(UInt32, (n // block) * padded)
    b = j // padded
    o = j - b * padded
    parts = dr.block_sum(dr.gather(type(x), x, b * block + o, o < block), ORDERED_BLOCK,
                         mode="evaluated")             # the input's type (Float, Float64)
    return block_sum(parts, pieces)


def ordered_sum(x):
    """The sum of the flat array ``x`` as a one-element array, bits a function of ``x``
    only (:func:`block_sum` of one block).

    >>> float(ordered_sum(Float([0.5] * 10000))[0])
    5000.0
    """
    n = dr.width(x)
    if n == 0:
        return Float([0.0])
    return block_sum(x, n)
