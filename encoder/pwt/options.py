"""Encoder options: stopping criteria, light bases, defaults and their checks.

* :class:`Target` -- the stopping criterion (``psnr``, ``rmse``, ``energy``,
  ``size`` or ``ratio``) and its value; :data:`DEFAULT_TARGET`.
* :func:`default_depth` -- the default the CLI documents (each light basis's
  size defaults are its own, :mod:`encoder.pwt.bases`).
* :func:`resolve_options` -- every option checked and defaulted, as
  :class:`EncoderOptions` (the ``--flag`` names stay those of ``pwt-encode``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pwt_mitsuba import wavelets
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError

from ..ptm import ptm_rgb_bytes
from .bases import BASES, BASIS_MODES, selected, size_options

__all__ = ["TARGETS", "DEFAULT_TARGET", "CODERS", "DEFAULT_CODER", "Target", "EncoderOptions",
           "ptm_rgb_bytes", "default_depth", "resolve_options", "check_max_planes"]

TARGETS = ("psnr", "rmse", "energy", "size", "ratio")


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


#: the stopping criterion when none is given: a quarter of the PTM-RGB size
DEFAULT_TARGET = Target("ratio", 0.25)
#: ``--coder``: ``lzma`` (LZMA2 on zig-zag byte planes, codec ``lzma2-raw``) or ``range``
#: (per-band discretised Laplace models, range coded, codec ``range-laplace-v2``;
#: :mod:`pwt_mitsuba.kinds.rangecode`)
CODERS = ("lzma", "range")
DEFAULT_CODER = "lzma"


@dataclass(frozen=True)
class EncoderOptions:
    """The checked options of one encoding (see :func:`resolve_options`)."""

    wavelet: str
    depth: int
    bits: int
    basis_mode: str          # one of BASIS_MODES
    coder: str               # one of CODERS: how the view blocks are entropy coded
    sizes: dict              # basis name -> its checked size (0: absent; the base: >= 0)
    spill_bytes: int
    progress: bool


def default_depth(width: int, height: int) -> int:
    """Packet depth leaving subbands of at least 16 x 16 texels (at most 3 levels).

    >>> default_depth(16, 16), default_depth(64, 32), default_depth(400, 400)
    (0, 1, 3)
    """
    d = 0
    while d < 3 and min(width, height) >> (d + 1) >= 16 and wavelets.max_depth(height, width) > d:
        d += 1
    return d


def resolve_options(btf: BTF, *, wavelet="cdf97", depth=None, bits=16, basis="auto",
                    coder=DEFAULT_CODER, spill_bytes=1 << 30, progress=True,
                    **sizes) -> EncoderOptions:
    """Check and default the encoder options for ``btf`` (errors name the CLI flag).

    ``sizes``: each light basis's size option (``max_degree``,
    ``pca_components``; :func:`encoder.pwt.bases.size_options`).  A basis
    ``basis`` does not select gets its smallest size (``basis="pca"``:
    max degree 0, the constant fitted for the residual bookkeeping, never stored).
    """
    wavelets._steps(wavelet)
    if basis not in BASIS_MODES:
        raise BTFError(btf.path, f"unknown --basis {basis!r}; use one of {', '.join(BASIS_MODES)}")
    values = size_options(sizes, "resolve_options")
    checked = {name: cls.resolve(btf, values[cls.option], selected(basis, name))
               for name, cls in BASES.items()}
    if depth is None:
        depth = default_depth(btf.width, btf.height)
    try:
        wavelets.check_shape(btf.height, btf.width, depth)
    except BTFError as e:
        raise BTFError(btf.path, e.problem) from None
    if not 2 <= int(bits) <= 24:
        raise BTFError(btf.path, f"--bits {bits} is out of range [2, 24]")
    if coder not in CODERS:
        raise BTFError(btf.path, f"unknown --coder {coder!r}; use one of {', '.join(CODERS)}")
    return EncoderOptions(wavelet=wavelet, depth=int(depth), bits=int(bits), basis_mode=basis,
                          coder=coder,
                          sizes=checked, spill_bytes=spill_bytes, progress=progress)


def check_max_planes(btf: BTF, max_planes) -> None:
    """``--max-planes`` is ``None``, ``"auto"`` or a positive int."""
    if max_planes is not None and max_planes != "auto":
        if not isinstance(max_planes, int) or max_planes < 1:
            raise BTFError(getattr(btf, "path", None),
                           f"--max-planes {max_planes} must be 'auto' or at least 1")
