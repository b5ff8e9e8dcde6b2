"""The coefficient store (in memory or spilled to a temporary file) and the view reader.

* :class:`CoefficientStore` -- chunks of per-view float arrays (the fitted
  wavelet coefficients), kept in memory, or in a temporary spill file when
  they exceed ``spill_bytes``.
* :class:`ViewReader` -- views of a BTF decoded ahead, in order, by one
  reader thread, so decoding overlaps the encoder's kernels.
* :func:`take_blocks` -- the gather that copies some views out of a chunk.

>>> from pwt_mitsuba import compute as C
>>> s = CoefficientStore(total_bytes=64, spill_bytes=16)     # spills
>>> s.put(0, C.Float([1.0, 2.0, 3.0]))
>>> C.to_numpy(s.get(0)).tolist()
[1.0, 2.0, 3.0]
>>> C.to_numpy(take_blocks(C.Float([0.0, 1, 2, 3, 4, 5]), [2, 0], 2)).tolist()
[4.0, 5.0, 0.0, 1.0]
>>> s.close()
"""

from __future__ import annotations

import tempfile

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import BTF

__all__ = ["CoefficientStore", "ViewReader", "take_blocks", "new_scope", "host", "drain"]


def drain():
    """Wait until every kernel this thread queued has run (``dr.sync_thread``).

    Dr.Jit launches LLVM kernels asynchronously: the Python thread goes on queueing the
    next chunk's kernels while the worker threads still run the last ones, and every
    queued kernel keeps its buffers alive.  Each stage therefore drains the queue at its
    chunk boundaries (:meth:`CoefficientStore.put` / :meth:`~CoefficientStore.get`,
    :meth:`ViewReader.get`), so the memory is that of about one chunk, as the encoder's
    estimates assume: a 256 x 256 x 151 x 151 encode peaked at 4.57 GiB without it and
    1.75 GiB with it, in 153 s and 147 s (same file).
    """
    dr.sync_thread()


class CoefficientStore:
    """Chunks of per-view float arrays, in memory or in a temporary spill file; every
    :meth:`put` and :meth:`get` first drains the kernel queue (:func:`drain`)."""

    def __init__(self, total_bytes, spill_bytes):
        self.in_memory = {}
        self.spill_index = {}            # key -> (offset, elements) in the spill file
        self.spill_file = None
        if total_bytes > spill_bytes:
            self.spill_file = tempfile.TemporaryFile(prefix="pwt-encode-")

    def put(self, key, arr):
        drain()
        if self.spill_file is None:
            self.in_memory[key] = arr
        else:
            self.spill_file.seek(0, 2)
            self.spill_index[key] = (self.spill_file.tell(), dr.width(arr))
            self.spill_file.write(memoryview(C.to_numpy(arr)))      # no bytes copy of the chunk

    def get(self, key):
        drain()
        if self.spill_file is None:
            return self.in_memory[key]
        import numpy as np
        offset, n = self.spill_index[key]
        self.spill_file.seek(offset)
        return C.Float(np.frombuffer(self.spill_file.read(n * 4), dtype=np.float32))

    def close(self):
        if self.spill_file is not None:
            self.spill_file.close()


def take_blocks(a, blocks, size):
    """The blocks ``blocks`` (indices) of ``size`` consecutive elements of ``a``, concatenated."""
    j = dr.arange(C.UInt32, len(blocks) * size)
    return dr.gather(C.Float, a, dr.gather(C.UInt32, C.UInt32(blocks), j // size) * size
                     + j % size)


def host(a, dtype="float64") -> list:
    """A backend array as a host list (one transfer)."""
    return C.to_numpy(a, dtype).tolist()


def new_scope():
    """Separate Dr.Jit's basic blocks before a thread uses another thread's arrays."""
    if C.backend_name == "llvm":
        dr.detail.new_scope(dr.JitBackend.LLVM)


class ViewReader:
    """Views of a BTF decoded ahead by one reader thread, in order.

    The readers spend their time in zlib, image decoders and numpy copies,
    which release the GIL, so decoding overlaps the encoder's kernels.  Each
    view is decoded without the finiteness check (a backend reduction that
    would wait for the encoder's queued kernels); the analysis
    (:func:`encoder.pwt.analysis.analyse`) counts non-finite values in its own
    per-view statistics.  Errors (a corrupt view) are raised by :meth:`get`.  It reads
    views ``first`` to ``end - 1`` (default: all).
    """

    def __init__(self, btf: BTF, ahead: int, first: int = 0, end: int | None = None):
        from concurrent.futures import ThreadPoolExecutor
        self.btf = btf
        self.ahead = max(1, int(ahead))
        self.end = btf.n_views if end is None else end
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pwt-read")
        self.futures = {}
        self.next_view = first
        import inspect
        try:          # a reader class that overrides view() may not take check_finite
            self.view_options = ({"check_finite": False}
                                 if "check_finite" in inspect.signature(btf.view).parameters
                                 else {})
        except (TypeError, ValueError):
            self.view_options = {}

    def _load(self, i):
        new_scope()                   # Dr.Jit: a new scope at each cross-thread hand-off
        y = self.btf.view(i, **self.view_options)   # finiteness: checked by the statistics
        dr.eval(y)
        return y

    def get(self, i: int):
        drain()
        while self.next_view < min(i + 1 + self.ahead, self.end):
            self.futures[self.next_view] = self.pool.submit(self._load, self.next_view)
            self.next_view += 1
        try:
            y = self.futures.pop(i).result()
            new_scope()
            return y
        except BaseException:
            self.close()
            raise

    def close(self):
        for f in self.futures.values():
            f.cancel()
        self.futures.clear()
        self.pool.shutdown(wait=True)
