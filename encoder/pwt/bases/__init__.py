"""The light bases of the PWT encoder: one protocol, one module per basis, a registry.

:class:`~.base.LightBasis` is what every stage asks of a basis (options,
candidates, fit, rate, file, report); :data:`BASES` holds the bases in file
order, the first being the base the others are completed against:

========================== =========================================================
:mod:`~.poly`              :class:`Polynomials` (``poly``, ``--max-degree``)
:mod:`~.principal`         :class:`PrincipalFunctions` (``pca``, ``--pca-components``)
========================== =========================================================

A new basis is a module with a :class:`LightBasis` subclass and its entry in
:data:`BASES` (its decoder side, a format change, is ``pwt_mitsuba/kinds/pwt.py``'s:
see ``docs/code-map.md``).

>>> list(BASES), BASIS_MODES
(['poly', 'pca'], ('poly', 'pca', 'auto'))
>>> [selected("pca", n) for n in BASES], size_options({"max_degree": 3})
([False, True], {'max_degree': 3, 'pca_components': None})
"""

from __future__ import annotations

from .base import LightBasis
from .poly import Polynomials
from .principal import PrincipalFunctions

__all__ = ["LightBasis", "Polynomials", "PrincipalFunctions", "BASES", "BASIS_MODES",
           "selected", "size_options", "header_options", "join_or"]

#: the light bases by name, in file order (the first: the closed-form base)
BASES = {b.name: b for b in (Polynomials, PrincipalFunctions)}
#: ``--basis``: one basis alone, or ``auto`` (every band group picks among all of them)
BASIS_MODES = (*BASES, "auto")

assert not next(iter(BASES.values())).tabulated, "the first basis is the closed-form base"


def selected(mode: str, name: str) -> bool:
    """May band groups choose basis ``name`` under ``--basis mode``?"""
    return mode in ("auto", name)


def size_options(given: dict, caller: str = "encode_pwt") -> dict:
    """Every basis's size option (:attr:`LightBasis.option`): ``given``, else its default."""
    known = {cls.option for cls in BASES.values()}
    for key in given:
        if key not in known:
            raise TypeError(f"{caller}() got an unexpected keyword argument {key!r}")
    return {cls.option: given.get(cls.option, cls.default) for cls in BASES.values()}


def header_options(header: dict) -> tuple:
    """``(basis mode, size options)`` that re-encode like a ``pwt`` file's header
    (files before ``basis_mode``: ``auto`` if they store tabulated functions)."""
    sizes = {}
    for cls in BASES.values():
        sizes.update(cls.options_from_header(header))
    mode = header.get("basis_mode") or ("auto" if int(header.get("pca_max", 0)) else "poly")
    return mode, sizes


def join_or(words) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    words = list(words)
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]
