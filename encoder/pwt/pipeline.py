"""``encode_pwt``: the encoder's pipeline, BTF -> ``.pwt``, one helper per stage."""

from __future__ import annotations

import os
import time

from pwt_mitsuba.btf import BTF
from pwt_mitsuba.pwtfile import table_bytes, write_pwt

from .allocation import channel_maxima
from .encoder import PWTEncoder
from .options import Target, check_max_planes, default_pca_components, ptm_rgb_bytes
from .ratecontrol import RateResult, quality, rate_control

__all__ = ["encode_pwt", "SAMPLING_TABLE_SHARE"]


def encode_pwt(btf: BTF, path, *, target: Target | None = None, wavelet="cdf97", depth=None,
               max_degree=6, bits=16, basis="auto", pca_components=None, max_planes=None,
               progress=True, inputs=(), spill_bytes=1 << 30) -> dict:
    """Encode ``btf`` into a ``.pwt`` file at ``path``; returns a report dict.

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

    Raises :class:`BTFError` with a clear message when a quality target cannot
    be met (e.g. the max-degree fit alone is too coarse) or a size budget is
    smaller than the smallest possible file.
    """
    check_max_planes(btf, max_planes)
    target = target or Target("ratio", 0.25)
    t_start = time.perf_counter()
    max_degree, degree_selection = _max_degree(btf, max_degree, basis)
    if pca_components is None and basis != "poly":
        pca_components = default_pca_components(btf, target)
    enc = PWTEncoder(btf, wavelet=wavelet, depth=depth, max_degree=max_degree, bits=bits,
                     basis=basis, pca_components=pca_components, spill_bytes=spill_bytes,
                     progress=progress)
    table_note = _sampling_table_choice(enc, target)
    try:
        enc.analyse()
        result, report = rate_control(enc, target, max_planes, path)
        report["sampling_table"] = table_note
        size = write_pwt(path, enc.header(result.delta), result.blocks,
                         inputs=[btf.path, *inputs])
        report.update(_file_report(enc, result, size, path, degree_selection))
        enc.timings["total_s"] = time.perf_counter() - t_start
        report["timings"] = dict(enc.timings)
        report["stat_passes"] = enc.n_stat_passes
        return report
    finally:
        enc.close()


#: a size-targeted file stores the sampling table only while it takes at most this share
#: of the budget
SAMPLING_TABLE_SHARE = 0.01


def _sampling_table_choice(enc, target) -> str:
    """Keep the light-sampling table in the header (``sampling="btf"``), or, for a size
    target it would take more than :data:`SAMPLING_TABLE_SHARE` of, leave it out (the
    ``pwt`` BSDF then computes it from the decoded views).  Returns the report's note."""
    n = table_bytes(enc.sampling)
    if target.is_size and n > SAMPLING_TABLE_SHARE * target.budget(enc.btf):
        enc.drop_sampling_table()
        return (f"omitted: {n} bytes, more than {100 * SAMPLING_TABLE_SHARE:g} % of the "
                f"{target.budget(enc.btf)}-byte budget")
    return f"stored: {n} bytes"


def _max_degree(btf, max_degree, basis):
    """``(max_degree, degree_selection)``: ``"auto"`` chosen by held-out lights."""
    if max_degree == "auto" and basis != "pca":      # (pca: the encoder fits degree 0)
        from ..degree import select_max_degree
        return select_max_degree(btf)
    return max_degree, None


def basis_use(choices) -> tuple:
    """``(degree histogram, basis use)`` of the chosen bands of every view."""
    hist, uses = {}, {"poly": 0, "pca": 0, "pruned": 0}
    for c in choices:
        for d, t in zip(c.degrees, c.principal_counts):
            key = f"pca{t}" if t else str(d)
            hist[key] = hist.get(key, 0) + 1
            uses["pca" if t else ("poly" if d >= 0 else "pruned")] += 1
    return dict(sorted(hist.items())), uses


def _file_report(enc, result: RateResult, size, path, degree_selection) -> dict:
    """The report's entries about the written file and the encoding."""
    a = enc.analysis
    ptm = ptm_rgb_bytes(enc.btf)
    hist, uses = basis_use(result.choices)
    planes = enc.planes_of(channel_maxima([d for c in result.choices for d in c.degrees],
                                          [t for c in result.choices for t in c.principal_counts]))
    return {
        **quality(result.distortion, a.n_values, a.peak, a.energy),
        "path": os.fspath(path), "bytes": size, "ptm_rgb_bytes": ptm, "planes": planes,
        "ratio_vs_ptm_rgb": size / ptm, "delta": result.delta, "wavelet": enc.wavelet,
        "depth": enc.depth, "max_degree": enc.max_degree, "bits": enc.bits,
        "degree_histogram": hist, "basis": enc.basis_mode,
        "pca_components": enc.layout.n_principal, "basis_use": uses,
        "fit_residual_mse": a.fit_residual_total / a.n_values, "peak": a.peak,
        "importance": a.importance,
        "degree_selection": degree_selection,
    }
