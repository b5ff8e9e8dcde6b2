"""One capture distributed by views: ``pwt-encode INPUT -o OUT --scheduler ADDRESS``
(or ``--workers N``, a local cluster).

:class:`DaskStages` is :func:`encoder.pwt.encode_pwt`'s ``stages``: the stages that read
the input's views run as Dask tasks (:mod:`encoder.batch.views`), the rate control, the
render plan and the writer stay here, on the client; the file is the one the local
encoder writes, byte for byte.  The input's views are split into groups of consecutive
views (:func:`view_groups`, about two per worker thread), and the encode goes:

1. one task: the sizes ``encode_pwt`` plans (``--max-degree auto`` reads sample views);
2. one task per group: fit, transform and measure its views; the coefficients stay on
   the worker (the task's result), the client gathers per view its band energies and
   sums, statistics, ``U^T V``, tabulated functions and light-sampling row;
3. the rate control here, on :class:`DistributedEncoder`: each pass of the rate model
   over the coefficients is one task per group returning per band of each view two
   floats (its quantisation error and bits at that step; the size target's sample round
   asks only the sample's views); each encoding round is one task per group, sent its
   views' choices per (subband, channel), returning their LZMA blocks and exact
   squared errors;
4. the render plan and the atomic writer of the local encoder.

Data moved per view: a few KB after the analysis, ``8 x bands`` bytes per rate-model
pass, its block per encoding round -- never a view, nor its coefficients.  The client's
sums run in the local encoder's order (the exact distortion chunk by chunk), so every
number the file holds is the local one.
"""

from __future__ import annotations

import time
import uuid

from pwt_mitsuba.errors import BTFError

from encoder.pwt.allocation import choose
from encoder.pwt.analysis import ViewParts, summarise
from encoder.pwt.bitstream import Encoded, ViewChoice, header_size, stored_counts
from encoder.pwt.encoder import PWTEncoder
from encoder.pwt.layout import chunk_ranges
from encoder.pwt.ratemodel import BandStats, RateModel

from . import views as V
from .cluster import gather_all

__all__ = ["DaskStages", "DistributedEncoder", "view_groups"]

LOST = "lost the Dask scheduler; no output was written"


def view_groups(n_views: int, n_groups: int) -> list:
    """``[(first, end), ...]``: ``n_views`` views in ``n_groups`` runs of consecutive
    views whose sizes differ by at most one.

    >>> view_groups(17, 4)
    [(0, 5), (5, 9), (9, 13), (13, 17)]
    """
    n_groups = max(1, min(n_groups, n_views))
    q, r = divmod(n_views, n_groups)
    out, v = [], 0
    for g in range(n_groups):
        w = q + (1 if g < r else 0)
        out.append((v, v + w))
        v += w
    return out


def _threads(client) -> int:
    info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) \
        else client.scheduler_info()
    return sum(int(w.get("nthreads", 1) or 1) for w in info["workers"].values())


def _takes_n_workers(client) -> bool:
    from .cluster import _takes_n_workers as t
    return t(client)


class DaskStages:
    """:func:`encoder.pwt.encode_pwt`'s stages on the cluster of ``client`` (see the
    module docstring), for the input at ``path`` (every worker must read it there).

    ``groups``: how many groups of views (default: two per worker thread, at least 2);
    ``sanitize``: workers replace NaN / Inf values as ``--sanitize`` does.
    ``counts`` holds the tasks submitted per stage (``plan``, ``analyse``, ``stats``,
    ``encode``) and ``sent_bytes`` the bytes of their arguments (pickled, the groups'
    futures left out: what the client sends), for reports and benchmarks.
    """

    def __init__(self, client, path, *, sanitize=False, groups=None):
        import os
        self.client = client
        self.path = os.path.abspath(os.fspath(path))
        self.sanitize = bool(sanitize)
        self.groups = groups
        self.counts = {"plan": 0, "analyse": 0, "stats": 0, "encode": 0}
        self.sent_bytes = 0
        self.run_id = uuid.uuid4().hex[:8]

    def job(self, options=None) -> dict:
        return {"input": self.path, "sanitize": self.sanitize, "options": options or {}}

    def submit(self, stage: str, fn, *args, **kwargs):
        import pickle
        from distributed import Future
        self.counts[stage] += 1
        self.sent_bytes += len(pickle.dumps(([x for x in args if not isinstance(x, Future)],
                                             kwargs)))
        key = f"pwt-encode-{stage}-{self.run_id}-{uuid.uuid4().hex[:8]}"
        return self.client.submit(fn, *args, key=key, pure=False, **kwargs)

    def gather(self, futures) -> list:
        return gather_all(self.client, futures, source=self.path, lost=LOST)

    def plan_sizes(self, btf, sizes, target, basis) -> tuple:
        """:func:`encoder.pwt.pipeline.plan_sizes` in one task."""
        fut = self.submit("plan", V.plan_task, self.job(), sizes, target, basis)
        sizes, planned, replaced = self.gather([fut])[0]
        _merge_replaced(btf, replaced)
        return sizes, planned

    def encoder(self, btf, **options) -> "DistributedEncoder":
        return DistributedEncoder(btf, self, **options)


def _merge_replaced(btf, replaced: dict) -> None:
    """``--sanitize``: the workers' counts of replaced values per view, into the client's
    :class:`~pwt_mitsuba.sanitize.SanitizedBTF` (a view counts once, as locally)."""
    if replaced and hasattr(btf, "replaced"):
        btf.replaced.update(replaced)


class _DaskRateModel(RateModel):
    """The rate model whose passes over the coefficients are tasks (memo, interpolation
    and the all-zero shortcut are :class:`~encoder.pwt.ratemodel.RateModel`'s)."""

    def __init__(self, enc):
        a = enc.analysis
        super().__init__(enc.layout, None, enc.chunks, enc.step_multipliers_array,
                         a.band_energy, a.max_scaled_coefficient, enc.dead_zone)
        self.enc = enc

    def measure(self, delta) -> BandStats:
        return self.enc.remote_stats(delta)


class DistributedEncoder(PWTEncoder):
    """A :class:`~encoder.pwt.PWTEncoder` whose per-view stages run on the cluster of
    ``stages`` (a :class:`DaskStages`); the rate control's queries are the local ones.

    ``view_ids[m]`` is the input's view the model's view ``m`` is (a :meth:`subset`
    sees some views); ``groups`` the groups' ``(first, end)`` and ``futures`` their
    :class:`~encoder.batch.views.ViewGroup` results on the workers.
    """

    def __init__(self, btf, stages: DaskStages, **options):
        progress = options.pop("progress", True)
        super().__init__(btf, progress=progress, sampling=None, **options)
        self.stages = stages
        self.job = stages.job({"wavelet": self.wavelet, "depth": self.depth, "bits": self.bits,
                               "coder": self.coder, "basis": self.basis_mode, "spill_bytes": self.spill_bytes,
                               **{b.option: b.size for b in self.bases.values()}})
        self.view_ids = list(range(btf.n_views))
        self.groups, self.futures, self.owner = [], [], True

    # -- phase 1 ----------------------------------------------------------------------
    def analyse(self):
        """One task per group (:func:`encoder.batch.views.analyse_task`), then the
        analysis, sampling table and rate model of every view here."""
        import numpy as np
        from pwt_mitsuba import compute as C
        from pwt_mitsuba.progress import Progress
        from pwt_mitsuba.sampling import SamplingTable
        st, btf = self.stages, self.btf
        n = st.groups or max(2, 2 * _threads(st.client))
        self.groups = view_groups(btf.n_views, n)
        topic = f"pwt-encode-progress-{st.run_id}"
        bar = Progress(btf.n_views, "pwt-encode: fit", enabled=self.progress)

        def on_event(event):
            if bar.done < bar.total:
                bar.update()
        subscribed = False
        if bar.enabled:
            try:
                st.client.subscribe_topic(topic, on_event)
                subscribed = True
            except Exception:                 # noqa: BLE001 -- progress is best effort
                topic = None
        else:
            topic = None
        t0 = time.perf_counter()
        try:
            self.futures = [st.submit("analyse", V.analyse_task, self.job, g0, g1, topic)
                            for g0, g1 in self.groups]
            summaries = st.gather([st.submit("analyse", V.summary_task, f)
                                   for f in self.futures])
        finally:
            if subscribed:
                try:
                    st.client.unsubscribe_topic(topic)
                except Exception:             # noqa: BLE001
                    pass
        if bar.enabled and bar.done < bar.total:
            bar.update(bar.total - bar.done)
        cat = lambda key: C.Float(np.concatenate([s[key] for s in summaries]))  # noqa: E731
        names = list(summaries[0]["projections"])
        parts = ViewParts(
            band_energy=cat("band_energy"), band_sum=cat("band_sum"), stats=[cat("stats")],
            projections={k: C.Float(np.concatenate([s["projections"][k] for s in summaries]))
                         for k in names},
            tables={k: [t for s in summaries for t in s["tables"][k]]
                    for k in summaries[0]["tables"]})
        for s in summaries:
            _merge_replaced(btf, s["replaced"])
        self.sampling = SamplingTable([q for s in summaries for q in s["rows"]],
                                      btf.n_views, btf.n_lights, btf.path)
        self.header_bytes = header_size(self)
        self.analysis = summarise(self, parts)
        self.rate_model = self._rate_model()
        self.timings["read_s"] = sum(s["read_s"] for s in summaries)    # on the workers
        self.timings["fit_s"] = time.perf_counter() - t0                 # wall, here
        self.timings["workers_analyse_s"] = sum(s["seconds"] for s in summaries)

    def _rate_model(self):
        return _DaskRateModel(self)

    def _by_group(self, model_views):
        """``[(group index, [(model view, view within the group), ...])]`` of the model's
        ``model_views`` (sorted), groups in order."""
        out, gi = [], 0
        for m in model_views:
            v = self.view_ids[m]
            while not self.groups[gi][0] <= v < self.groups[gi][1]:
                gi += 1
            if not out or out[-1][0] != gi:
                out.append((gi, []))
            out[-1][1].append((m, v - self.groups[gi][0]))
        return out

    # -- phase 2 ----------------------------------------------------------------------
    def remote_stats(self, delta) -> BandStats:
        """One rate-model pass at step ``delta``: a task per group of the model's views."""
        import numpy as np
        from pwt_mitsuba import compute as C
        st = self.stages
        futs = []
        for gi, members in self._by_group(range(self.n_model_views)):
            g0, g1 = self.groups[gi]
            local = None if len(members) == g1 - g0 else [v for _, v in members]
            futs.append(st.submit("stats", V.stats_task, self.futures[gi], delta, local))
        res = st.gather(futs)
        return BandStats(C.Float(np.concatenate([q for q, _ in res])),
                         C.Float(np.concatenate([b for _, b in res])))

    def encode_all(self, delta, kappa, caps=None, label=None, *, views=None, exact=True,
                   blocks=True) -> Encoded:
        """:func:`encoder.pwt.bitstream.encode_all` with one task per group."""
        from pwt_mitsuba.progress import Progress
        from encoder.pwt.store import host
        allocation = choose(self, delta, self.rate_model.stats(delta), kappa, caps)
        ns3 = self.layout.n_subbands * 3
        n_views = self.n_model_views
        want = list(range(n_views)) if views is None else sorted(set(int(v) for v in views))
        wanted = set(want)
        flat = {name: host(c, "int32") for name, c in allocation.choices.items()}
        choices = [ViewChoice({name: t[v * ns3:(v + 1) * ns3] for name, t in flat.items()})
                   for v in range(n_views)]
        st = self.stages
        groups = self._by_group(want)
        futs = []
        for gi, members in groups:
            coded = [(local, choices[m].choices, stored_counts(allocation, m))
                     for m, local in members]
            futs.append(st.submit("encode", V.encode_task, self.futures[gi], delta, coded,
                                  blocks=blocks, exact=exact))
        res = st.gather(futs)
        prog = Progress(len(want), label or "pwt-encode: write",
                        enabled=self.progress and label is not None)
        prog.update(len(want))
        out_blocks, per_view = [], {}
        for (gi, members), r in zip(groups, res):
            if blocks:
                out_blocks.extend(r["blocks"])
            if exact:
                per_view.update({m: d for (m, _), d in zip(members, r["distortion"])})
        dist = 0.0
        if exact:           # the local order: per chunk, then its views
            for v0, v1 in self.chunks:
                if any(v0 <= v < v1 for v in want):
                    dist += sum(per_view[v] for v in range(v0, v1) if v in wanted)
        return Encoded(blocks=out_blocks if blocks else None,
                       distortion=dist + self.analysis.fit_residual_total if exact else None,
                       choices=choices,
                       estimated_bytes=[allocation.bytes_per_view[v] for v in want])

    def subset(self, views) -> "DistributedEncoder":
        """An encoder that sees only ``views`` (their coefficients stay on the workers)."""
        import copy
        views = sorted(set(int(v) for v in views))
        sub = copy.copy(self)
        sub.owner = False
        sub.n_model_views = len(views)
        sub.view_ids = [self.view_ids[v] for v in views]
        sub.chunks = chunk_ranges(sub.n_model_views, self.views_per_chunk)
        sub.analysis = self.subset_analysis(views)
        sub.rate_model = sub._rate_model()
        return sub

    def close(self):
        """Release the groups on the workers (a :meth:`subset` releases nothing)."""
        if self.owner and self.futures:
            futs, self.futures = self.futures, []
            try:
                self.stages.client.cancel(futs)
            except Exception:                 # noqa: BLE001 -- the cluster may be gone
                pass

