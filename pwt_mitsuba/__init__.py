"""pwt-mitsuba: Polynomial Wavelet Tree compression of BTFs, rendered in Mitsuba 3.

This package holds everything a renderer needs without the encoder: the BTF
data model (:mod:`pwt_mitsuba.btf`), direction sets and the paraboloid map
(:mod:`pwt_mitsuba.directions`), the readers and writers of every BTF file
format (:mod:`pwt_mitsuba.formats`) and, later, the Mitsuba plugins.
It never imports :mod:`encoder`.
"""

__version__ = "0.1.0"

from .errors import BTFError  # noqa: E402,F401


def register(variant: str | None = None) -> list:
    """Register the Mitsuba plugins (``btf``, ``pwt``) for ``variant`` or the active one.

    Registration is per variant: call again after each ``mi.set_variant``.
    """
    from .plugins import register as _register
    return _register(variant)


def _register_active():
    try:
        import mitsuba as mi
        if mi.variant():
            register()
    except ImportError:  # pragma: no cover - mitsuba is a dependency
        pass


_register_active()
