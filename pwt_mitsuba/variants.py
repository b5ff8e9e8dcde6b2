"""Choice of the Mitsuba variant used by the project's tools.

:func:`default_variant` returns ``$PWT_VARIANT`` when set, else ``llvm_ad_rgb``
when Dr.Jit's LLVM backend is usable, else ``scalar_rgb``.  Any variant that
:func:`unsupported_reason` accepts may be asked for explicitly: the ``scalar``,
``llvm`` and ``cuda`` backends (with or without ``_ad``), in ``rgb``, ``mono``
or ``spectral`` colour, optionally ``_polarized``; the BSDFs need single
precision (their half-float stores widen bits into float32), so ``*_double``
variants are refused.

Example
-------
>>> default_variant() in ("llvm_ad_rgb", "scalar_rgb") or bool(os.environ.get("PWT_VARIANT"))
True
>>> unsupported_reason("llvm_ad_spectral_polarized") is None
True
>>> unsupported_reason("scalar_rgb_double")
"the btf and pwt BSDFs need a single-precision variant (their half-float stores widen to float32); use 'scalar_rgb'"
"""

from __future__ import annotations

import os

import drjit as dr

__all__ = ["default_variant", "ensure_variant", "unsupported_reason", "check_supported"]

_BACKENDS = ("scalar", "llvm", "cuda")
_COLOURS = ("rgb", "mono", "spectral")


def unsupported_reason(variant: str) -> str | None:
    """``None`` when the ``btf`` and ``pwt`` BSDFs can run in ``variant``, else why not (one line).

    Supported: ``{scalar,llvm,cuda}[_ad]_{rgb,mono,spectral}[_polarized]``.
    """
    parts = str(variant).split("_")
    if parts and parts[-1] == "double":
        single = "_".join(parts[:-1])
        return ("the btf and pwt BSDFs need a single-precision variant (their half-float "
                f"stores widen to float32); use {single!r}")
    p = list(parts)
    ok = bool(p) and p.pop(0) in _BACKENDS
    if ok and p and p[0] == "ad":
        p.pop(0)
    ok = ok and bool(p) and p.pop(0) in _COLOURS
    if ok and p and p[0] == "polarized":
        p.pop(0)
    if ok and not p:
        return None
    return ("the btf and pwt BSDFs support the variants "
            "{scalar,llvm,cuda}[_ad]_{rgb,mono,spectral}[_polarized] only")


def check_supported(variant: str) -> str:
    """``variant`` if :func:`unsupported_reason` accepts it, else :class:`BTFError` (one line)."""
    why = unsupported_reason(variant)
    if why is not None:
        from .errors import BTFError
        raise BTFError(None, f"Mitsuba variant {variant!r}: {why}")
    return variant


def default_variant() -> str:
    env = os.environ.get("PWT_VARIANT", "").strip()
    if env:
        return env
    if dr.has_backend(dr.JitBackend.LLVM):
        return "llvm_ad_rgb"
    return "scalar_rgb"


def ensure_variant(variant: str | None = None) -> str:
    """Activate ``variant`` (or keep the active one, or the default); return its name."""
    import mitsuba as mi
    if variant is None:
        variant = mi.variant() or default_variant()
    if mi.variant() != variant:
        if variant not in mi.variants():
            from .errors import BTFError
            raise BTFError(None, f"Mitsuba variant {variant!r} is not available; "
                                 f"available: {', '.join(mi.variants())}")
        try:
            mi.set_variant(variant)
        except (ImportError, RuntimeError) as e:
            from .errors import BTFError
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise BTFError(None, f"Mitsuba variant {variant!r} cannot start here"
                                 f"{' (no CUDA device?)' if variant.startswith('cuda') else ''}"
                                 f": {first}") from None
    return variant
