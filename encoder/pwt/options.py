"""Encoder options: stopping criteria, light bases, defaults and their checks.

* :class:`Target` -- the stopping criterion (``psnr``, ``rmse``, ``energy``,
  ``size`` or ``ratio``) and its value.
* :func:`default_pca_components`, :func:`default_depth` -- the defaults the
  CLI documents.
* :func:`resolve_options` -- every option checked and defaulted, as
  :class:`EncoderOptions` (the ``--flag`` names stay those of ``pwt-encode``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pwt_mitsuba import wavelets
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError

__all__ = ["TARGETS", "BASES", "DEFAULT_PCA_COMPONENTS", "Target", "EncoderOptions",
           "ptm_rgb_bytes", "default_pca_components", "default_depth", "resolve_options",
           "check_max_planes"]

TARGETS = ("psnr", "rmse", "energy", "size", "ratio")
#: light bases a subband may use: polynomials only, tabulated principal functions only, or both
#: (``"pca"`` is the CLI's name of the principal-functions-only mode)
BASES = ("poly", "pca", "auto")
#: principal light functions a view may store by default (--pca-components) when the
#: encoder is not told the budget; :func:`default_pca_components` scales it with the budget
DEFAULT_PCA_COMPONENTS = 8


@dataclass(frozen=True)
class Target:
    """A stopping criterion: ``kind`` in :data:`TARGETS` and its value."""

    kind: str
    value: float

    def __post_init__(self):
        if self.kind not in TARGETS:
            raise BTFError(None, f"unknown stopping criterion {self.kind!r}; use one of "
                                 f"{', '.join(TARGETS)}")
        v = float(self.value)
        ok = {"psnr": v > 0, "rmse": v > 0, "energy": 0 < v < 1, "size": v >= 1,
              "ratio": v > 0}[self.kind]
        if not (ok and math.isfinite(v)):
            raise BTFError(None, f"--{self.kind} {self.value} is out of range")

    @property
    def is_size(self) -> bool:
        return self.kind in ("size", "ratio")

    def budget(self, btf) -> int:
        """The size budget in bytes of a size target for ``btf`` (``size`` or ``ratio`` x
        PTM-RGB bytes)."""
        return int(self.value if self.kind == "size" else self.value * ptm_rgb_bytes(btf))


@dataclass(frozen=True)
class EncoderOptions:
    """The checked options of one encoding (see :func:`resolve_options`)."""

    wavelet: str
    depth: int
    max_degree: int
    bits: int
    basis_mode: str          # one of BASES
    n_principal: int         # most principal light functions a view stores (0: poly)
    spill_bytes: int
    progress: bool


def ptm_rgb_bytes(btf: BTF) -> int:
    """Size of an RGB-PTM of ``btf``: 18 bytes per texel per view."""
    return 18 * btf.width * btf.height * btf.n_views


def default_pca_components(btf: BTF, target: Target) -> int:
    """Default ``--pca-components``: the most principal functions a view may store.

    More functions lower the fit floor (the error no budget gets below) but
    cost encoding time, and pay only when the budget can afford their
    coefficients.  So the default grows with the budget: ``round(32 * R)``
    clamped to [8, 16] for a budget of ``R`` times the PTM-RGB bytes (8 at
    the default 25 %, 16 from 50 %), and 16 for quality targets; above 8 only
    with at least 5 lights per function (small light sets keep
    ``min(8, n_lights - 1)``).  (Measured on the built-in corduroy at 50 %: 8
    functions +2.9 dB over PTM-RGB, 16 functions +3.1 dB.)

    >>> from pwt_mitsuba.btf import FunctionBTF
    >>> from pwt_mitsuba.directions import Directions
    >>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
    >>> b = FunctionBTF(lambda i: None, d, d, 8, 8)
    >>> [default_pca_components(b, Target("ratio", r)) for r in (0.1, 0.25, 0.375, 0.5)]
    [8, 8, 8, 8]
    >>> b = FunctionBTF(lambda i: None, Directions.ubo81(), Directions.ubo81(), 8, 8)
    >>> [default_pca_components(b, Target(k, v)) for k, v in (("ratio", 0.25), ("ratio", 0.375),
    ...                                                      ("ratio", 0.5), ("psnr", 40))]
    [8, 12, 16, 16]
    """
    if target.kind == "ratio":
        r = target.value
    elif target.kind == "size":
        r = target.value / ptm_rgb_bytes(btf)
    else:
        r = 1.0
    base = max(1, min(DEFAULT_PCA_COMPONENTS, btf.n_lights - 1))
    k = min(16, max(DEFAULT_PCA_COMPONENTS, int(round(32.0 * r))))
    return max(base, min(k, btf.n_lights // 5))


def default_depth(width: int, height: int) -> int:
    """Packet depth leaving subbands of at least 16 x 16 texels (at most 3 levels).

    >>> default_depth(16, 16), default_depth(64, 32), default_depth(400, 400)
    (0, 1, 3)
    """
    d = 0
    while d < 3 and min(width, height) >> (d + 1) >= 16 and wavelets.max_depth(height, width) > d:
        d += 1
    return d


def resolve_options(btf: BTF, *, wavelet="cdf97", depth=None, max_degree=6, bits=16,
                    basis="auto", pca_components=None, spill_bytes=1 << 30,
                    progress=True) -> EncoderOptions:
    """Check and default the encoder options for ``btf`` (errors name the CLI flag).

    ``basis="pca"`` (principal functions only) fits the constant polynomial
    for the residual bookkeeping but never stores it: its max degree is 0.
    """
    wavelets._steps(wavelet)
    if basis not in BASES:
        raise BTFError(btf.path, f"unknown --basis {basis!r}; use one of {', '.join(BASES)}")
    k_max = min(64, btf.n_lights - 1)
    if pca_components is None:                 # default: 8, or fewer for small light sets
        pca_components = max(1, min(DEFAULT_PCA_COMPONENTS, k_max))
    if basis != "poly" and not 1 <= int(pca_components) <= k_max:
        raise BTFError(btf.path, f"--pca-components {pca_components} is out of range "
                                 f"[1, {k_max}]")
    if basis == "pca":
        max_degree = 0          # the constant is fitted (residual bookkeeping), never stored
    if depth is None:
        depth = default_depth(btf.width, btf.height)
    try:
        wavelets.check_shape(btf.height, btf.width, depth)
    except BTFError as e:
        raise BTFError(btf.path, e.problem) from None
    if not 2 <= int(bits) <= 24:
        raise BTFError(btf.path, f"--bits {bits} is out of range [2, 24]")
    if max_degree < 0 or max_degree > 12:
        raise BTFError(btf.path, f"--max-degree {max_degree} is out of range [0, 12]")
    return EncoderOptions(wavelet=wavelet, depth=int(depth), max_degree=int(max_degree),
                          bits=int(bits), basis_mode=basis,
                          n_principal=0 if basis == "poly" else int(pca_components),
                          spill_bytes=spill_bytes, progress=progress)


def check_max_planes(btf: BTF, max_planes) -> None:
    """``--max-planes`` is ``None``, ``"auto"`` or a positive int."""
    if max_planes is not None and max_planes != "auto":
        if not isinstance(max_planes, int) or max_planes < 1:
            raise BTFError(getattr(btf, "path", None),
                           f"--max-planes {max_planes} must be 'auto' or at least 1")
