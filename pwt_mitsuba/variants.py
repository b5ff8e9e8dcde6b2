"""Choice of the Mitsuba variant used by the project's tools.

:func:`default_variant` returns ``$PWT_VARIANT`` when set, else ``llvm_ad_rgb``
when Dr.Jit's LLVM backend is usable, else ``scalar_rgb``.  ``cuda_ad_rgb`` is
supported when asked for explicitly.

Example
-------
>>> default_variant() in ("llvm_ad_rgb", "scalar_rgb") or bool(os.environ.get("PWT_VARIANT"))
True
"""

from __future__ import annotations

import os

import drjit as dr

__all__ = ["default_variant", "ensure_variant"]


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
        mi.set_variant(variant)
    return variant
