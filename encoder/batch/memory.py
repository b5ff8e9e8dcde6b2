"""What one encode task needs of a worker's memory, from the encoder's measured peaks.

:func:`encode_peak_bytes` is a fit to the peak RSS the encoder was measured at (README,
"Real size"; ``make test-slow``), after the queue drain of :mod:`encoder.pwt.store`:

* 400^2 x 151^2 DFMF (views of 290 MB): measured 2.64 GiB, estimated 2.80 + 0.05 (factors);
* 256^2 x 151^2 DFMF (119 MB): measured 1.75 GiB, estimated 1.92 + 0.02;
* 256^2 x 81^2 ``.rbtf`` (64 MB): measured 1.62 - 1.9 GiB, estimated 1.64.

peak = :data:`BASE_BYTES` (interpreter, Dr.Jit, Mitsuba, kernels) + :data:`VIEW_FACTOR`
x one decoded view (float32 RGB: the reader's look-ahead, the fit's temporaries) + the
coefficient store where it stays in memory (below the encoder's 1 GiB spill threshold;
otherwise one 64 MB chunk) + the input file where its reader holds it whole (UBO2014
factors).  It is an estimate: ``pwt-batch`` refuses a task that cannot fit any worker and
sizes a local cluster's workers with it, it does not police them.

>>> est = encode_peak_bytes(n_views=151, n_lights=151, width=400, height=400)
>>> 2.6 < est / 2 ** 30 < 3.0
True
"""

from __future__ import annotations

import os

__all__ = ["encode_peak_bytes", "btf_peak_bytes", "BASE_BYTES", "VIEW_FACTOR",
           "format_gib"]

#: what a worker process holds before any data: Python, Dr.Jit, Mitsuba, compiled kernels
BASE_BYTES = int(1.25 * 2 ** 30)
#: decoded views the encoder holds at its peak (look-ahead, fit temporaries)
VIEW_FACTOR = 5.5
#: the encoder's coefficient store spills to a file above this (``encode_pwt``'s default)
SPILL_BYTES = 1 << 30
#: one store chunk (:data:`encoder.pwt.layout.CHUNK_ELEMENTS` floats)
CHUNK_BYTES = (1 << 24) * 4
#: light functions a view's coefficients hold at most, for the store estimate
MAX_FUNCTIONS = 60


def encode_peak_bytes(n_views: int, n_lights: int, width: int, height: int,
                      held_bytes: int = 0) -> int:
    """Estimated peak RSS of ``pwt-encode`` on a capture of this size (see the module
    docstring); ``held_bytes``: what the input's reader keeps in memory."""
    texels = width * height
    view = n_lights * texels * 3 * 4
    store = n_views * texels * 3 * 4 * min(n_lights, MAX_FUNCTIONS)
    store = store if store <= SPILL_BYTES else CHUNK_BYTES
    return int(BASE_BYTES + VIEW_FACTOR * view + store + held_bytes)


def _held_bytes(btf) -> int:
    """Bytes the reader of ``btf`` holds for as long as it is open: a UBO2014 file's
    factors (about the file), nothing for the per-view formats."""
    if not str(getattr(btf, "format", "")).startswith("ubo2014"):
        return 0
    try:
        return os.path.getsize(btf.path)
    except (OSError, TypeError):
        return 0


def btf_peak_bytes(btf) -> int:
    """:func:`encode_peak_bytes` of an opened BTF."""
    return encode_peak_bytes(btf.n_views, btf.n_lights, btf.width, btf.height,
                             _held_bytes(btf))


def format_gib(n) -> str:
    """``n`` bytes in GiB, two decimals.

    >>> format_gib(3 * 2 ** 29)
    '1.50 GiB'
    """
    return f"{n / 2 ** 30:.2f} GiB"
