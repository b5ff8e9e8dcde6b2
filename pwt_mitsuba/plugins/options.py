"""The parameters both BSDFs take and parse the same way: ``filename``, ``filter_type``,
``sampling`` / ``sampling_cosine``.

``to_uv`` / ``uv_scale`` are :class:`~pwt_mitsuba.plugins.uvmap.UVMap`'s; the shared base
class reads them all in ``_init_common`` (:mod:`pwt_mitsuba.plugins.base`).
"""

from __future__ import annotations

import os

import mitsuba as mi

from ..errors import BTFError

__all__ = ["resolve_filename", "FILTER_TYPES", "DEFAULT_FILTER_TYPE", "filter_type",
           "SAMPLINGS", "DEFAULT_SAMPLING", "DEFAULT_COSINE_FRACTION", "sampling_options"]


def resolve_filename(props, plugin: str) -> str:
    """The ``filename`` parameter resolved by Mitsuba's file resolver; :class:`BTFError`
    when it is missing or names no file."""
    if "filename" not in props:
        raise BTFError(None, f"{plugin}: the 'filename' parameter is required")
    name = str(props.get("filename"))
    fr = mi.file_resolver()
    path = str(fr.resolve(name))
    if not os.path.exists(path):
        raise BTFError(path, f"{plugin}: file not found")
    return path


#: values of the ``filter_type`` parameter (both BSDFs)
FILTER_TYPES = ("bilinear", "stochastic")
#: the ``filter_type`` parameter's default (both BSDFs, the scenes in ``scenes/``, the
#: CLIs): ``stochastic`` measured 1.7-2.2 x faster in the all-BTF scene and 13-25 % lower
#: image error at equal time (``bench/filtering.py``); one ``eval`` is then an unbiased
#: estimate of the ``bilinear`` value.  Whatever needs that exact, deterministic value
#: (decoder comparisons, gradients, checks against ``pwt-eval``) asks for ``bilinear``.
DEFAULT_FILTER_TYPE = "stochastic"


def filter_type(props, plugin: str, path=None) -> str:
    """The ``filter_type`` parameter (default :data:`DEFAULT_FILTER_TYPE`); :class:`BTFError`
    otherwise.

    >>> filter_type({}, "pwt")
    'stochastic'
    >>> filter_type({"filter_type": " Bilinear "}, "pwt")
    'bilinear'
    """
    val = str(props.get("filter_type", DEFAULT_FILTER_TYPE)).strip().lower()
    if val not in FILTER_TYPES:
        raise BTFError(path, f"{plugin}: filter_type must be one of "
                             f"{', '.join(FILTER_TYPES)}, not {val!r}")
    return val


#: values of the ``sampling`` parameter (both BSDFs)
SAMPLINGS = ("cosine", "btf")
#: the ``sampling`` parameter's default
DEFAULT_SAMPLING = "btf"
#: the ``sampling_cosine`` parameter's default: the fraction of ``btf`` samples drawn
#: cosine-weighted
DEFAULT_COSINE_FRACTION = 0.1


def sampling_options(props, plugin: str, path=None) -> tuple:
    """``(sampling, sampling_cosine)`` from the properties; :class:`BTFError` otherwise."""
    val = str(props.get("sampling", DEFAULT_SAMPLING)).strip().lower()
    if val not in SAMPLINGS:
        raise BTFError(path, f"{plugin}: sampling must be one of {', '.join(SAMPLINGS)}, "
                             f"not {val!r}")
    frac = float(props.get("sampling_cosine", DEFAULT_COSINE_FRACTION))
    if not 0.0 < frac <= 1.0:
        raise BTFError(path, f"{plugin}: sampling_cosine must be in (0, 1], not {frac:g} "
                             f"(a positive fraction keeps every direction reachable)")
    return val, frac
