"""pwt_mitsuba.compute: sums whose bits depend on the data only (block_sum, ordered_sum)."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

from pwt_mitsuba import compute as C

llvm_only = pytest.mark.skipif(C.backend_name != "llvm", reason="the LLVM backend's thread pool")


@pytest.fixture
def thread_counts():
    """Set Dr.Jit's LLVM thread count in turn; restored afterwards."""
    before = dr.thread_count()
    yield lambda n: dr.set_thread_count(n)
    dr.set_thread_count(before)


@llvm_only
@pytest.mark.parametrize("n,block", [(1 << 20, 1 << 18), (5 * 100003, 100003), (1 << 22, 1 << 22),
                                     (2500 * 400, 2500)])
def test_block_sum_bits_do_not_follow_threads_or_scheduling(thread_counts, n, block):
    """dr.block_sum of a few large blocks rounds by the thread count (and, symbolic, by the
    threads' order); C.block_sum gives the same bits at 1-8 threads, run after run, close
    to the float64 sums."""
    x_host = np.random.default_rng(3).standard_normal(n).astype(np.float32) * 100
    got = set()
    for t in (1, 2, 3, 8, 2):
        thread_counts(t)
        v = C.block_sum(C.Float(x_host) * 1.0, block)       # an unevaluated input
        dr.eval(v)
        got.add(C.to_numpy(v).tobytes())
    assert len(got) == 1
    want = x_host.astype(np.float64).reshape(-1, block).sum(axis=1)
    np.testing.assert_allclose(C.to_numpy(v, "float64"), want, rtol=1e-5, atol=1e-5 * block)
    assert float(C.ordered_sum(C.Float(x_host))[0]) == pytest.approx(want.sum(), rel=1e-5)


def test_block_sum_refuses_partial_blocks_and_sums_nothing():
    with pytest.raises(ValueError):
        C.block_sum(C.Float([1.0, 2.0, 3.0]), 2)
    assert float(C.ordered_sum(C.Float([]))[0]) == 0.0
