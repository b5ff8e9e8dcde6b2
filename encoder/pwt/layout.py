"""Where a view's coefficients lie: light functions, colour channels, subbands, texels.

A view stores, per light function ``k``, opponent channel ``ch`` and wavelet
packet subband ``s``, one *band* of ``subband_texels`` coefficients; bands are
numbered ``(k * 3 + ch) * n_subbands + s`` and a view is ``n_bands`` such
bands in a row.  The light functions are, in order:

* ``n_base`` functions of the base basis (the polynomials,
  :mod:`encoder.pwt.bases.poly`), stored as they are;
* per tabulated basis (:mod:`encoder.pwt.bases`, in registry order), as many
  functions completing the span of the previous ones and its own (fitted,
  never stored);
* per tabulated basis, its functions, stored in the view's block.

The first ``n_span`` are an orthonormal basis of the span of all of them (the
exact distortion is measured in it).

>>> lay = BandLayout(n_base=6, n_tabulated=(2,), n_subbands=4, subband_height=8,
...                  subband_width=8, poly_cum=(0, 1, 3, 6))
>>> lay.n_span, lay.n_functions, lay.n_bands, lay.view_elements
(8, 10, 120, 7680)
>>> lay.band(k=1, channel=2, subband=3), lay.stored(0), lay.stored(1)
(23, (0, 6), (8, 2))
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BandLayout", "chunk_ranges", "CHUNK_ELEMENTS"]

#: a store chunk (views whose coefficients are concatenated) holds at most this many floats
CHUNK_ELEMENTS = 1 << 24


@dataclass(frozen=True)
class BandLayout:
    """The band layout of every view of one encoding."""

    n_base: int              # functions of the base basis (polynomials)
    n_tabulated: tuple       # per tabulated basis (registry order): functions a view may store
    n_subbands: int          # wavelet packet subbands, 4 ** depth
    subband_height: int
    subband_width: int
    poly_cum: tuple          # the file's degree tables: poly_cum[d + 1] base functions of degree <= d

    @property
    def n_completion(self) -> int:
        """Functions completing the span (fitted, never stored): one per tabulated function."""
        return sum(self.n_tabulated)

    @property
    def n_span(self) -> int:
        """The base's functions plus the completion of the tabulated functions' span."""
        return self.n_base + self.n_completion

    @property
    def n_functions(self) -> int:
        """Light functions fitted per view (base, completion, tabulated)."""
        return self.n_span + self.n_completion

    @property
    def subband_texels(self) -> int:
        return self.subband_height * self.subband_width

    @property
    def n_bands(self) -> int:
        """Bands per view: (function, channel, subband)."""
        return self.n_functions * 3 * self.n_subbands

    @property
    def view_elements(self) -> int:
        """Coefficients per view."""
        return self.n_bands * self.subband_texels

    def band(self, k: int, channel: int, subband: int) -> int:
        """Band number of light function ``k``, opponent ``channel``, ``subband``."""
        return (k * 3 + channel) * self.n_subbands + subband

    def stored(self, i: int) -> tuple:
        """``(first function, count)`` of basis ``i``'s stored functions (0: the base)."""
        if i == 0:
            return 0, self.n_base
        return self.n_span + sum(self.n_tabulated[:i - 1]), self.n_tabulated[i - 1]


def chunk_ranges(n_views: int, views_per_chunk: int) -> list:
    """``[(first, end), ...]``: consecutive chunks of at most ``views_per_chunk`` views.

    >>> chunk_ranges(5, 2)
    [(0, 2), (2, 4), (4, 5)]
    """
    return [(v, min(v + views_per_chunk, n_views)) for v in range(0, n_views, views_per_chunk)]
