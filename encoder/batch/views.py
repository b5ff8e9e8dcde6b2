"""What the tasks of one capture distributed by views run on a worker (``pwt-encode
--scheduler`` / ``--workers``; the client side is :mod:`encoder.batch.single`).

A *group* is a run of consecutive views of one input.  Every task gets the input's path
and the encoder's options (a small dict, the *job*), never array data: workers read their
views from the shared file system.

* :func:`plan_task` -- the sizes :func:`encoder.pwt.pipeline.plan_sizes` chooses
  (``--max-degree auto`` reads sample views).
* :func:`analyse_task` -- read, fit, transform and measure a group's views
  (:func:`encoder.pwt.analysis.measure_views`) and their light-sampling rows: a
  :class:`ViewGroup`, which stays in the worker's memory as the task's result (Dask
  runs the group's later tasks where it is); :func:`summary_task` is the part the
  client's rate control needs (per view and band: energy and sum; per view: its
  statistics, its ``U^T V``, its tabulated functions, its sampling row), a few KB a view.
* :func:`stats_task` -- the rate model's per-band statistics of the group's views (or of
  some of them) at one step (:meth:`encoder.pwt.ratemodel.RateModel.array_stats`).
* :func:`encode_task` -- the LZMA blocks and exact squared errors of some of the group's
  views at one step, under the client's choice per (subband, channel)
  (:func:`encoder.pwt.bitstream.encode_chunk`).

Every view's results depend on that view only (the per-view stages' sums depend on the
data only, not on the views measured with it), so the client's concatenations are what
the local encoder computes, bit for bit.  A group pickles as its recipe (job and views):
moved to another worker, or spilled to disk by Dask, it is measured again from the input
there, never sent as coefficients; its ``sizeof`` is its coefficients' bytes, so Dask's
scheduler counts it as the large object it is.
"""

from __future__ import annotations

import dataclasses
import threading
import time

__all__ = ["ViewGroup", "plan_task", "analyse_task", "summary_task", "stats_task",
           "encode_task", "open_input"]


def open_input(job: dict):
    """The job's input (with ``--sanitize``: its :class:`~pwt_mitsuba.sanitize.SanitizedBTF`)."""
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.sanitize import SanitizedBTF
    btf = open_btf(job["input"])
    return SanitizedBTF(btf) if job.get("sanitize") else btf


def _replaced(btf) -> dict:
    """``--sanitize``: the NaN / Inf values replaced per view read (else empty)."""
    return dict(getattr(btf, "replaced", {}) or {})


def _new_scope():
    from encoder.pwt.store import new_scope
    new_scope()        # Dr.Jit: arrays of another thread's task may be used here


def plan_task(job: dict, sizes: dict, target, basis) -> tuple:
    """``(sizes, report entries, replaced)`` of :func:`encoder.pwt.pipeline.plan_sizes`."""
    from encoder.pwt.pipeline import plan_sizes
    btf = open_input(job)
    sizes, planned = plan_sizes(btf, sizes, target, basis)
    return sizes, planned, _replaced(btf)


def _progress(topic):
    """``on_view()`` sending one event per view to the client (Dask's event log), or
    ``None`` outside a worker."""
    if not topic:
        return None
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        return None
    return lambda: worker.log_event(topic, 1)


class ViewGroup:
    """Views ``first .. end - 1`` of the job's input, measured (see the module docstring).

    ``enc`` is a :class:`~encoder.pwt.PWTEncoder` whose views are the group's (numbered
    from 0: its store, ``chunks`` and ``analysis`` cover the group only); ``summary`` is
    what :func:`summary_task` returns.
    """

    def __init__(self, job: dict, first: int, end: int, topic=None):
        from pwt_mitsuba import compute as C
        from pwt_mitsuba.sampling import light_rows
        from encoder.pwt.analysis import Analysis, ViewStatistics, measure_views
        from encoder.pwt.encoder import PWTEncoder
        from encoder.pwt.layout import chunk_ranges
        from encoder.pwt.ratemodel import RateModel
        from encoder.pwt.store import host
        self.job, self.first, self.end, self.topic = job, first, end, topic
        self.lock = threading.Lock()
        t0 = time.perf_counter()
        btf = open_input(job)
        enc = PWTEncoder(btf, progress=False, sampling=None, **job["options"])
        enc.n_model_views = end - first
        enc.chunks = chunk_ranges(end - first, enc.views_per_chunk)
        parts, store, t_read, t_fit = measure_views(enc, first, end, on_view=_progress(topic))
        enc.store = store
        rows = light_rows(btf, range(first, end))
        n = len(dataclasses.fields(ViewStatistics))
        all_stats = _concat(parts.stats)
        stats = host(all_stats)
        views = [ViewStatistics(*stats[i * n:(i + 1) * n]) for i in range(end - first)]
        # the group's own analysis: what its encode tasks read (tables, projections)
        enc.analysis = Analysis(
            band_energy=parts.band_energy, projections=parts.projections, tables=parts.tables,
            fit_residual=[max(v.residual_energy, 0.0) for v in views],
            energy=sum(v.energy for v in views), peak=max(v.peak for v in views),
            max_scaled_coefficient=max(v.max_scaled_coefficient for v in views),
            importance={}, n_values=(end - first) * btf.n_lights * btf.width * btf.height * 3)
        enc.rate_model = RateModel(enc.layout, store, enc.chunks, enc.step_multipliers_array,
                                   parts.band_energy, enc.analysis.max_scaled_coefficient,
                                   enc.dead_zone)
        self.enc = enc
        self.nbytes = (end - first) * enc.layout.view_elements * 4
        f32 = lambda a: C.to_numpy(a, "float32")          # noqa: E731 -- the wire format
        self.summary = {
            "first": first, "end": end,
            "band_energy": f32(parts.band_energy), "band_sum": f32(parts.band_sum),
            "stats": f32(all_stats),
            "projections": {k: f32(v) for k, v in parts.projections.items()},
            "tables": parts.tables, "rows": rows, "replaced": _replaced(btf),
            "read_s": t_read, "fit_s": t_fit, "seconds": time.perf_counter() - t0,
        }

    def __reduce__(self):
        return (ViewGroup, (self.job, self.first, self.end))   # its recipe, not its arrays

    def close(self):
        self.enc.close()


def _concat(parts):
    import drjit as dr
    return parts[0] if len(parts) == 1 else dr.concat(parts)


def _sizeof_group(group) -> int:
    return int(getattr(group, "nbytes", 0)) + 1024


try:                                    # Dask's memory accounting of a group
    from dask.sizeof import sizeof as _sizeof
    _sizeof.register(ViewGroup)(_sizeof_group)
except ImportError:                     # pragma: no cover -- only workers load this module
    pass


def analyse_task(job: dict, first: int, end: int, topic=None) -> ViewGroup:
    """Measure views ``first .. end - 1`` (a :class:`ViewGroup`); one event per view on
    the Dask topic ``topic`` (the client's progress line)."""
    _new_scope()
    return ViewGroup(job, first, end, topic)


def summary_task(group: ViewGroup) -> dict:
    """What the client's analysis needs of ``group`` (numpy arrays and lists: see
    :class:`ViewGroup`)."""
    return group.summary


def stats_task(group: ViewGroup, delta: float, views=None) -> tuple:
    """``(quantisation error, bits)`` per band of the group's ``views`` (numbers within
    the group, sorted; ``None``: all) at step ``delta``, as float32 arrays
    ``[view][band]``."""
    import drjit as dr
    from pwt_mitsuba import compute as C
    from encoder.pwt.store import take_blocks
    _new_scope()
    enc = group.enc
    lay = enc.layout
    parts = []
    with group.lock:
        for ci, (c0, c1) in enumerate(enc.chunks):
            if views is None:
                parts.append(enc.rate_model.chunk_stats(ci, delta))
                continue
            mine = [v - c0 for v in views if c0 <= v < c1]
            if mine:
                cw = take_blocks(enc.store.get(ci), mine, lay.view_elements)
                dr.eval(cw)
                parts.append(enc.rate_model.array_stats(cw, delta))
        qerr = _concat([p.quantisation_error for p in parts])
        bits = _concat([p.bits for p in parts])
        dr.eval(qerr, bits)
        return C.to_numpy(qerr, "float32"), C.to_numpy(bits, "float32")


class _Choices:
    """The allocation :func:`encoder.pwt.bitstream.encode_chunk` reads: per basis name
    the choice of every (view, subband, channel) of the group, as backend arrays (views
    not asked for: the basis's ``none``; their errors are not returned)."""

    def __init__(self, enc, n_views, coded):
        from pwt_mitsuba import compute as C
        ns3 = enc.layout.n_subbands * 3
        flat = {name: [b.none] * (n_views * ns3) for name, b in enc.bases.items()}
        for v, choices, _ in coded:
            for name, table in choices.items():
                flat[name][v * ns3:(v + 1) * ns3] = table
        self.choices = {name: C.Int32(t) for name, t in flat.items()}


def encode_task(group: ViewGroup, delta: float, coded: list, *, blocks=True,
                exact=True) -> dict:
    """The views ``coded`` (``[(view within the group, {basis: choice table}, {tabulated
    basis: functions stored})]``, sorted) at step ``delta``: ``{"blocks": their LZMA
    blocks (or None), "distortion": their exact squared errors (or None)}``."""
    from encoder.pwt.bitstream import Coder, ViewChoice, encode_chunk
    _new_scope()
    enc = group.enc
    alloc = _Choices(enc, group.end - group.first, coded)
    coder = Coder(enc.coder) if blocks else None
    dist = []
    with group.lock:
        for ci, (c0, c1) in enumerate(enc.chunks):
            mine = [(v, ViewChoice(dict(ch)), stored) for v, ch, stored in coded
                    if c0 <= v < c1]
            if not mine:
                continue
            dv = encode_chunk(enc, alloc, enc.store.get(ci), delta, c0, c1, mine, coder,
                              exact=exact)
            if exact:
                dist.extend(dv[v - c0] for v, _, _ in mine)
        return {"blocks": coder.blocks() if blocks else None,
                "distortion": dist if exact else None}
