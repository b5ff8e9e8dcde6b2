"""The ``.pwt`` kinds (``pwt``, ``ptm-rgb``, ``ptm-lrgb``, ``pca``): one class each.

Everything that differs between the kinds of a ``.pwt`` file lives here: the
writers of each kind's header and view blocks (``pwt_header``, ``pwt_block``,
``ptm_header``, ``ptm_block``, ``pca_header``, ``pca_block``, ... in the kind's
module, re-exported here) and the classes that read them, which both the reader
(:class:`pwt_mitsuba.pwtfile.PWTBTF`, whose ``kind`` is one) and the ``pwt`` BSDF
(:mod:`pwt_mitsuba.plugins.pwt_bsdf`) go through instead of testing the kind's
name.  The byte layouts are in ``docs/format.md``; the container around them
(signature, CRCs, view table) is :mod:`pwt_mitsuba.pwtfile`'s.

Every kind is linear in a small set of light basis functions (see
:mod:`pwt_mitsuba.planes`): a view decodes to **coefficient planes**
``P[k, j](x, y)`` (light function k, colour channel j) that are weighted by
the light basis ``b_k(light)``.

Adding a fifth kind means adding one module ``kinds/<name>.py`` with its header and
block writers and a subclass of :class:`Kind`, listing the class in
:data:`KIND_CLASSES`, and an encoder; the class implements:

File side (an instance belongs to one file, built by
:class:`~pwt_mitsuba.pwtfile.PWTBTF` from its path, version, light directions,
texel size and CRC-checked blocks):

* ``parse(h)`` -- check the kind-specific header fields of header ``h``
  and keep them as attributes (``f.kind.depth``, ``f.kind.components``, ...);
  raise ``ValueError`` / ``BTFError``;
* ``check_block(i, blob)`` -- the stored block of view ``i`` -> its payload
  (checked size, or decompressed within the bound the header implies);
  ``payload(i)`` (inherited) reads and checks it;
* ``poly_rows(dirs)`` -- the closed-form light basis at ``dirs`` (host rows);
* ``light_rows(dirs, view, tables)`` -- the rows of ``light_matrix``
  (default: the cached ``poly_rows``);
* ``eval_view(i, blob, lights)`` -- view ``i`` (payload ``blob``) at any lights,
  ``[n, H, W, 3]`` RGB;
* ``plane_layout()`` and ``view_planes(i)`` -- the coefficient planes
  (``[n_planes, H, W]``, basis function major, colour channel minor);
* ``tabulated_functions(i)`` -- ``(K, flat [light][K])`` tabulated light
  functions of view ``i`` (default ``(0, [])``);
* ``summary_fields()`` -- extra fields of ``f.summary()``.

Render side (called by the ``pwt`` BSDF; the trace-time methods run once per
traced kernel, so the Python dispatch costs nothing per lane):

* ``check_render(path)`` -- refuse header data a render cannot use;
* ``nonzero_planes(i)`` -- the planes of view ``i`` that are not all zero;
* ``always_stored`` -- planes stored even when zero everywhere;
* ``render_wavelet`` -- the wavelet of the mip pyramid's partial reconstructions;
* ``render_basis(u, v)`` -- the light basis at clamped paraboloid light
  coordinates (Mitsuba ``Float`` lists);
* ``plane_factors(plane_ids, b)`` -- per stored plane (accumulator, factor);
* ``texel_value(views, b, accumulate, tabulated)`` -- the ``Color3f`` value
  from the 3 interpolated views.

Example
-------
>>> k = kind_class(None, "ptm-lrgb")()
>>> k.plane_layout()
{'kind': 'ptm-lrgb', 'n_basis': 6, 'n_colour': 1, 'n_planes': 9}
>>> kind_class("x.pwt", "brdf")
Traceback (most recent call last):
...
pwt_mitsuba.errors.BTFError: x.pwt: unknown .pwt kind 'brdf' (known: pwt, ptm-rgb, ptm-lrgb, pca)
"""

from __future__ import annotations

from ..errors import BTFError
from .base import Kind, base_header, monomial_exponents, monomial_rows, n_monomials, ptm_rows
from .pca import PCAKind, pca_block, pca_header
from .ptm import PTMLRGBKind, PTMRGBKind, ptm_block, ptm_header
from .pwt import (
    CODECS,
    LZMA_CODEC,
    LZMA_FILTERS,
    RANGE_CODEC,
    OPPONENT,
    PCA_SCALE,
    PWTKind,
    band_order,
    pwt_block,
    pwt_header,
    pwt_payload,
    range_block,
    quantise_functions,
    tabulated_basis,
)

__all__ = ["Kind", "PWTKind", "PTMRGBKind", "PTMLRGBKind", "PCAKind", "KIND_CLASSES", "KINDS",
           "kind_class", "base_header", "pwt_header", "pwt_payload", "pwt_block", "band_order",
           "quantise_functions", "tabulated_basis", "ptm_header", "ptm_block", "pca_header",
           "pca_block", "OPPONENT", "LZMA_FILTERS", "CODECS", "LZMA_CODEC", "RANGE_CODEC",
           "range_block", "PCA_SCALE", "n_monomials", "monomial_exponents", "monomial_rows", "ptm_rows"]

#: the kinds, by the header's ``kind``
KIND_CLASSES = {c.name: c for c in (PWTKind, PTMRGBKind, PTMLRGBKind, PCAKind)}
KINDS = tuple(KIND_CLASSES)


def kind_class(path, name) -> type:
    """The :class:`Kind` subclass of header kind ``name``; :class:`BTFError` naming
    ``path`` for an unknown kind."""
    cls = KIND_CLASSES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise BTFError(path, f"unknown .pwt kind {name!r} (known: {', '.join(KINDS)})")
    return cls
