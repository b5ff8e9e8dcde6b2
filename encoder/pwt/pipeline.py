"""``encode_pwt``: the encoder's pipeline, BTF -> ``.pwt``, one helper per stage."""

from __future__ import annotations

import os
import time

from pwt_mitsuba.btf import BTF
from pwt_mitsuba.pwtfile import table_bytes, write_pwt

from ..render_plan import plan_render, rotation_reserve
from .allocation import channel_maxima
from .bases import BASES, selected, size_options
from .encoder import PWTEncoder
from .options import DEFAULT_CODER, DEFAULT_TARGET, Target, check_max_planes, ptm_rgb_bytes
from .ratecontrol import RateResult, quality, rate_control

__all__ = ["encode_pwt", "LocalStages", "SAMPLING_TABLE_SHARE", "plan_sizes"]


def encode_pwt(btf: BTF, path, *, target: Target | None = None, wavelet="cdf97", depth=None,
               bits=16, basis="auto", coder=None, max_planes=None, progress=True, inputs=(),
               spill_bytes=1 << 30, render_budget=None, stages=None, **sizes) -> dict:
    """Encode ``btf`` into a ``.pwt`` file at ``path``; returns a report dict.

    ``sizes`` are the light bases' size options (:mod:`encoder.pwt.bases`):
    ``max_degree`` (default 6) and ``pca_components`` (default: scaled with
    the budget, :func:`encoder.pwt.bases.principal.default_pca_components`);
    ``basis`` (``poly``, ``pca`` or ``auto``) says which a band may use.

    The report holds ``bytes`` (file size), ``budget_bytes`` (size targets),
    ``ptm_rgb_bytes``, ``mse``/``rmse``/``psnr`` over the measured lights
    (exact, computed from the written coefficients), ``delta``, the degree
    histogram, per-subband ``importance`` and ``timings``.

    ``max_degree="auto"`` chooses the highest polynomial degree by held-out
    lights (:func:`encoder.degree.select_max_degree`): the degree whose fit
    predicts unmeasured lights best, which is what rendering needs (a high
    degree lowers the error at the measured lights but oscillates between
    them); the report then holds ``degree_selection``.

    ``max_planes`` is a render budget: the ``pwt`` BSDF's lookup cost grows
    with the coefficient planes it stores per view (one per light function
    and colour channel any band uses), so with ``max_planes`` the encoder caps,
    per colour channel, the polynomial degree and the number of principal
    functions until at most that many planes remain (greedy, by the smallest
    rate-distortion loss per plane saved; :func:`encoder.pwt.allocation.limit_planes`),
    then runs the rate control within those caps; ``max_planes="auto"`` drops
    only planes whose loss is negligible (the distortion grows by at most
    ``AUTO_PLANES_LOSS``, 1 %, at the step the rate control starts from).
    The report's ``planes`` is what the file's bands use.

    ``render_budget`` (bytes per texel and view; default: 16, as an aim that a tiny
    file, whose store cannot reach it, passes with the smallest rank) bounds what the ``pwt``
    BSDF holds to render the file: the encoder chooses the rank of its principal-plane
    store for the written file (:func:`encoder.render_plan.plan_render`: the smallest
    rank within 5 % of the file's RMSE that fits the budget) and records it in the
    header; the report's ``render`` holds the choice, its bytes and estimated error.

    ``stages`` says where the per-view stages run (:class:`LocalStages`, the default:
    in this process; :class:`encoder.batch.single.DaskStages`: as Dask tasks, the rate
    control here); the file is the same.

    Raises :class:`BTFError` with a clear message when a quality target cannot
    be met (e.g. the max-degree fit alone is too coarse) or a size budget is
    smaller than the smallest possible file.
    """
    check_max_planes(btf, max_planes)
    target = target or DEFAULT_TARGET
    budget = target.budget(btf) if target.is_size else None
    t_start = time.perf_counter()
    stages = stages or LocalStages()
    sizes, planned = stages.plan_sizes(btf, size_options(sizes), target, basis)
    enc = stages.encoder(btf, wavelet=wavelet, depth=depth, bits=bits, basis=basis,
                         coder=coder or DEFAULT_CODER, spill_bytes=spill_bytes, progress=progress, **sizes)
    try:
        enc.analyse()
        table_note = _sampling_table_choice(enc, budget)
        # the principal subspace's room in the header (plan_render stores it when it fits)
        reserve = rotation_reserve(btf.n_views, enc.n_planes, budget)
        enc.header_bytes += reserve
        result, report = rate_control(enc, target, budget, max_planes, path)
        report["sampling_table"] = table_note
        t0 = time.perf_counter()
        hdr = enc.header(result.delta)
        render = plan_render(hdr, result.blocks, result.distortion, budget=render_budget,
                             path=path, progress=progress, size_budget=budget)
        if render.get("store") == "principal":
            enc.render_rank = render["rank"]
            enc.render_rotation = render.pop("rotation")
            hdr = enc.header(result.delta)
        render["rotation_reserve"] = reserve
        enc.timings["render_plan_s"] = time.perf_counter() - t0
        report["render"] = render
        size = write_pwt(path, hdr, result.blocks, inputs=[btf.path, *inputs])
        report.update(_file_report(enc, result, size, path, planned))
        enc.timings["total_s"] = time.perf_counter() - t_start
        report["timings"] = dict(enc.timings)
        report["stat_passes"] = enc.n_stat_passes
        return report
    finally:
        enc.close()


class LocalStages:
    """Where :func:`encode_pwt` runs the stages that read the input's views: in this
    process.  (:class:`encoder.batch.single.DaskStages` runs them as Dask tasks.)"""

    def plan_sizes(self, btf, sizes, target, basis) -> tuple:
        """:func:`plan_sizes` (``max_degree="auto"`` reads sample views)."""
        return plan_sizes(btf, sizes, target, basis)

    def encoder(self, btf, **options) -> PWTEncoder:
        """The encoder whose :meth:`~PWTEncoder.analyse` reads every view."""
        return PWTEncoder(btf, **options)


#: a size-targeted file stores the sampling table only while it takes at most this share
#: of the budget
SAMPLING_TABLE_SHARE = 0.01


def _sampling_table_choice(enc, budget) -> str:
    """Keep the light-sampling table in the header (``sampling="btf"``), or, for a size
    ``budget`` it would take more than :data:`SAMPLING_TABLE_SHARE` of, leave it out (the
    ``pwt`` BSDF then computes it from the decoded views).  Returns the report's note."""
    n = table_bytes(enc.sampling)
    if budget is not None and n > SAMPLING_TABLE_SHARE * budget:
        enc.drop_sampling_table()
        return (f"omitted: {n} bytes, more than {100 * SAMPLING_TABLE_SHARE:g} % of the "
                f"{budget}-byte budget")
    return f"stored: {n} bytes"


def plan_sizes(btf, sizes, target, basis) -> tuple:
    """``(sizes, report)``: every basis's :meth:`~encoder.pwt.bases.LightBasis.plan` (the
    defaults chosen before the encoder starts, e.g. ``max_degree="auto"`` by held-out
    lights) and the report entries they add."""
    out, report = dict(sizes), {}
    for name, cls in BASES.items():
        out[cls.option], extra = cls.plan(btf, sizes[cls.option], target, selected(basis, name))
        report.update(extra)
    return out, report


def basis_use(bases, choices) -> tuple:
    """``(degree histogram, basis use)`` of the chosen bands of every view (a band
    counts for the last basis it does not leave unused, as in
    :func:`~encoder.pwt.allocation.channel_maxima`)."""
    hist, uses = {}, {**{name: 0 for name in bases}, "pruned": 0}
    for c in choices:
        for group in zip(*c.choices.values()):
            key, use = "-1", "pruned"
            for (name, basis), x in reversed(list(zip(bases.items(), group))):
                if x != basis.none:
                    key, use = basis.histogram_key(x), name
                    break
            hist[key] = hist.get(key, 0) + 1
            uses[use] += 1
    return dict(sorted(hist.items())), uses


def _file_report(enc, result: RateResult, size, path, planned) -> dict:
    """The report's entries about the written file and the encoding."""
    a = enc.analysis
    ptm = ptm_rgb_bytes(enc.btf)
    hist, uses = basis_use(enc.bases, result.choices)
    planes = enc.planes_of(channel_maxima(*([x for c in result.choices for x in c.choices[n]]
                                            for n in enc.bases)))
    return {
        **quality(result.distortion, a.n_values, a.peak, a.energy),
        "path": os.fspath(path), "bytes": size, "ptm_rgb_bytes": ptm, "planes": planes,
        "ratio_vs_ptm_rgb": size / ptm, "delta": result.delta, "wavelet": enc.wavelet,
        "depth": enc.depth, "bits": enc.bits, "coder": enc.coder,
        **{b.option: b.size for b in enc.bases.values()},
        "degree_histogram": hist, "basis": enc.basis_mode, "basis_use": uses,
        "fit_residual_mse": a.fit_residual_total / a.n_values, "peak": a.peak,
        "importance": a.importance,
        **planned,
    }
