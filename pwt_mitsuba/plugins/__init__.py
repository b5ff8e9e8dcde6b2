"""Mitsuba plugins of pwt-mitsuba: the ``btf`` BSDF (any BTF file, uncompressed) and the
``pwt`` BSDF (any ``.pwt`` file); neither needs the encoder.

Registration is per Mitsuba variant: a Python BSDF class binds the ``mi.BSDF``
of the variant active when it is defined.  :func:`register` activates the variant it
is given (default: the active one), builds the classes for it and registers them;
``import pwt_mitsuba`` calls it when a supported variant is already set.  Call
``pwt_mitsuba.register()`` again after switching to a variant not registered yet
(registering one twice returns the first registration's names).

The BSDFs run in every single-precision variant (``scalar`` / ``llvm`` /
``cuda``, ``rgb`` / ``mono`` / ``spectral``, polarized or not): they compute
linear sRGB and :func:`~pwt_mitsuba.plugins.spectrum.from_rgb` converts it to
the variant's ``Spectrum``.  :func:`register` refuses other variants
(``*_double``) with one line (:func:`pwt_mitsuba.variants.unsupported_reason`);
in spectral variants it also loads Mitsuba's RGB-to-spectrum table.

Example
-------
>>> import mitsuba as mi
>>> _ = mi.set_variant("scalar_rgb")
>>> register()
['btf', 'pwt']
"""

from __future__ import annotations

__all__ = ["register", "registered"]

_done = {}


def register(variant: str | None = None) -> list:
    """Activate ``variant`` (default: keep the active one, else the default variant) and
    register the plugins for it; return their names."""
    import mitsuba as mi
    from ..variants import check_supported, ensure_variant
    if variant is not None:
        check_supported(variant)              # before switching to it
    variant = check_supported(ensure_variant(variant))
    if variant in _done:
        return list(_done[variant])
    from . import btf_bsdf, pwt_bsdf, spectrum
    if spectrum.mode() == "spectral":
        spectrum.coefficient_table()          # read once; a bad table is reported here
    classes = {"btf": btf_bsdf.make_class(), "pwt": pwt_bsdf.make_class()}
    for name, cls in classes.items():
        mi.register_bsdf(name, (lambda c: (lambda props: c(props)))(cls))
    _done[variant] = tuple(classes)
    return list(classes)


def registered() -> dict:
    """Variants with registered plugins and the plugin names."""
    return dict(_done)
