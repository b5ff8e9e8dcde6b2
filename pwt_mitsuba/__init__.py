"""pwt-mitsuba: Polynomial Wavelet Tree compression of BTFs, rendered in Mitsuba 3.

This package holds everything a renderer needs without the encoder: the BTF
data model (:mod:`pwt_mitsuba.btf`), direction sets and the paraboloid map
(:mod:`pwt_mitsuba.directions`), the readers and writers of every BTF file
format (:mod:`pwt_mitsuba.formats`, ``open_btf`` / ``write_btf``), the ``.pwt``
container (:mod:`pwt_mitsuba.pwtfile`) and its kinds (:mod:`pwt_mitsuba.kinds`),
and the Mitsuba BSDFs ``btf`` and ``pwt`` (:mod:`pwt_mitsuba.plugins`).
It never imports :mod:`encoder`.

``import pwt_mitsuba`` registers the BSDFs for the active Mitsuba variant when
there is one the BSDFs support; :func:`register` does it for any variant (again
after every ``mi.set_variant``).
"""

__version__ = "0.1.0"

from .errors import BTFError  # noqa: E402,F401


def register(variant: str | None = None) -> list:
    """Register the Mitsuba plugins (``btf``, ``pwt``) for ``variant`` or the active one.

    Registration is per variant: call again after each ``mi.set_variant``.
    Every single-precision variant works (rgb, mono, spectral, polarized; see
    :mod:`pwt_mitsuba.plugins.spectrum` for colour); others raise
    :class:`BTFError` with one line.
    """
    from .plugins import register as _register
    return _register(variant)


def _register_active():
    """On import: register for the active variant when there is one the BSDFs support
    (an unsupported one is left alone here; an explicit :func:`register` says why)."""
    try:
        import mitsuba as mi
        from .variants import unsupported_reason
        if mi.variant() and unsupported_reason(mi.variant()) is None:
            register()
    except ImportError:  # pragma: no cover - mitsuba is a dependency
        pass


_register_active()
