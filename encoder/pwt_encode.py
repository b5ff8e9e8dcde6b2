"""The old import path of the PWT encoder: use :mod:`encoder.pwt` instead.

Kept only for ``bench/render_bench.py`` and ``bench/load_memory.py`` (edited
elsewhere at the time of the split into the :mod:`encoder.pwt` package);
remove it once they import :mod:`encoder.pwt`.
"""

from encoder.pwt import (AUTO_PLANES_LOSS, BASES, DEFAULT_PCA_COMPONENTS, ENCODE_FILTERS,  # noqa: F401
                         STEP_GRID, TARGETS, PWTEncoder, Target, channel_maxima, count_planes,
                         default_depth, default_pca_components, encode_pwt, ptm_rgb_bytes)

__all__ = ["Target", "TARGETS", "BASES", "encode_pwt", "ptm_rgb_bytes", "default_depth",
           "default_pca_components", "PWTEncoder"]
