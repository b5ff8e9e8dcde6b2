"""The Polynomial Wavelet Tree encoder (Baril et al. 2008): BTF -> ``.pwt``.

:func:`encode_pwt` runs the pipeline; each stage is one module:

========================= ==============================================================
:mod:`~.options`          stopping criteria (:class:`Target`), defaults, option checks
:mod:`~.bases`            the light bases: protocol (:class:`LightBasis`), registry, one
                          module per basis (polynomials, principal light functions)
:mod:`~.layout`           where a view's coefficients lie (bands, chunks)
:mod:`~.store`            the coefficient store (memory / spill file), the reader thread
:mod:`~.span`             a batch of views' light functions: span, fit operator, projections
:mod:`~.analysis`         phase 1: fit, wavelet packets, statistics
:mod:`~.ratemodel`        per-band error and bits at a step (grid statistics, interpolation)
:mod:`~.allocation`       the rate-distortion choice per band, the plane budget
:mod:`~.bitstream`        payloads, LZMA pool, header, exact distortion
:mod:`~.ratecontrol`      the root finder, size-target and quality-target loops
:mod:`~.encoder`          :class:`PWTEncoder`: the state the stages share
:mod:`~.pipeline`         :func:`encode_pwt` and its report
========================= ==============================================================

Per view, following the paper:

1. **fit** every texel's light dependence with the orthonormal graded
   polynomial basis of :func:`encoder.fit.polynomial_basis` in the paraboloid light
   coordinates (one ``dr.matmul`` for the whole view), in an orthonormal
   opponent colour space (:data:`pwt_mitsuba.kinds.OPPONENT`);
2. **wavelet packet** decomposition (:mod:`pwt_mitsuba.wavelets`) of each
   coefficient image -- linear, so identical to fitting the wavelet
   coefficients of the light images, but ``n_basis`` instead of ``n_lights``
   transforms;
3. **importance statistics** per band (view, subband, channel, basis
   function): energy, plus per-subband energy of the light-varying part, mean
   and variance (reported);
4. **rate-distortion allocation**: a global quantiser step ``delta`` (per
   subband ``delta / sqrt(w_s)``, ``w_s`` the wavelet synthesis weight, so the
   pixel-domain error is uniform); for every (view, subband, channel) the
   polynomial degree (``-1`` = subband pruned) or count of principal light
   functions minimising ``distortion + lambda * bytes`` with
   ``lambda = (4 ln 2 / 3) delta**2``, bytes estimated from the empirical
   entropy of the quantised integers (measured at grid steps
   ``exp(g * STEP_GRID)`` and interpolated between, so a search costs a few
   passes over the coefficients); ``delta`` is found by regula falsi on these
   estimates so that the stopping criterion holds, then checked against the
   real file (actual LZMA2 bytes; exact distortion by inverse transform), and
   corrected until it does.  Size budgets first solve roughly on the model of
   a sample of the views (every ``n_views // 16``-th) and calibrate it with
   those views' real LZMA bytes, so one full entropy-coding pass normally
   suffices; quality targets check the exact distortion without entropy
   coding and code the blocks once.  LZMA runs on a thread pool.

Stopping criteria (exactly one): ``psnr`` (dB, peak = max reference value),
``rmse``, ``energy`` (fraction of the BTF's energy sum(value**2) kept, i.e.
error energy <= (1 - F) * energy), ``size`` (bytes) or ``ratio`` (fraction of
the PTM-RGB size 18 x texels x views).  Default: ``ratio 0.25``.

Light bases: "principal" names PWT's tabulated per-view principal light
functions (``--basis pca`` / ``--pca-components`` on the command line and
``pca_max`` in the header keep their names); "PCA" alone is the per-view PCA
baseline of :mod:`encoder.pca`.

Streaming: views are read in batches (a reader thread decodes ahead; each
batch's principal light functions come from one batched solve,
:mod:`pwt_mitsuba.subspace`); the fitted wavelet coefficients
(``n_basis / n_lights`` of the data) are kept in memory, or in a temporary
spill file when they exceed ``spill_bytes``.

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((15, 8, 8, 3), 0.5), d, d, 8, 8)
>>> p = os.path.join(tempfile.mkdtemp(), "x.pwt")
>>> r = encode_pwt(b, p, target=Target("ratio", 0.5), depth=1, max_degree=2, progress=False)
>>> r["bytes"] <= r["budget_bytes"], r["rmse"] < 1e-3
(True, True)
"""

from .allocation import AUTO_PLANES_LOSS, PlaneCaps, channel_maxima, count_planes
from .bases import BASES, BASIS_MODES, LightBasis
from .bases.principal import DEFAULT_PCA_COMPONENTS, default_pca_components
from .bitstream import ENCODE_FILTERS
from .encoder import PWTEncoder
from .options import DEFAULT_TARGET, TARGETS, Target, default_depth, ptm_rgb_bytes
from .pipeline import encode_pwt
from .ratemodel import STEP_GRID

__all__ = ["Target", "TARGETS", "DEFAULT_TARGET", "BASES", "BASIS_MODES", "LightBasis",
           "encode_pwt", "ptm_rgb_bytes", "default_depth", "default_pca_components",
           "PWTEncoder", "DEFAULT_PCA_COMPONENTS", "STEP_GRID", "AUTO_PLANES_LOSS",
           "ENCODE_FILTERS", "PlaneCaps", "count_planes", "channel_maxima"]
