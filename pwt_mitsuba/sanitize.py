"""Non-finite values in BTF views: where they are, and a wrapper that cleans them.

Readers reject a view holding NaN or Inf (:meth:`pwt_mitsuba.btf.BTF.view`
raises a :class:`~pwt_mitsuba.errors.BTFError` whose message comes from
:func:`describe_nonfinite`, defined in :mod:`pwt_mitsuba.btf` and re-exported here:
the file, the view, and the light, texel and channel of the first bad value).  :class:`SanitizedBTF` -- the ``--sanitize``
option of ``pwt-convert`` and ``pwt-encode`` -- instead replaces every
non-finite value by 0 and counts them per view.

Only values of decoded views are cleaned: a reader that finds NaN or Inf in
its own stored data (e.g. in the factors of a UBO2014 file) still reports the
file as corrupt.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
>>> def view(i):
...     t = [0.5] * (3 * 2 * 2 * 3)
...     t[5] = float("nan")                    # light 0, row 0, column 1, blue
...     return C.tensor(t, (3, 2, 2, 3))
>>> b = FunctionBTF(view, d, d, 2, 2, name="holes")
>>> try:
...     b.view(1)
... except Exception as e:
...     print(e)
view 1 (theta=45, phi=0) holds 1 NaN or Inf value(s); the first at light 0 (theta=0, phi=0), texel x=1, y=0, channel 2
>>> s = SanitizedBTF(b)
>>> float(s.view(1).array[5]), s.replaced, s.total_replaced
(0.0, {1: 1}, 1)
"""

from __future__ import annotations

import drjit as dr

from . import compute as C
from .btf import BTF, count_nonfinite, describe_nonfinite, first_nonfinite  # noqa: F401

__all__ = ["SanitizedBTF", "count_nonfinite", "first_nonfinite", "describe_nonfinite"]


class SanitizedBTF(BTF):
    """``btf`` with every NaN / Inf value of its views replaced by ``value`` (0).

    ``replaced`` maps each view decoded so far to its number of replaced
    values (a view read again is counted once); ``total_replaced`` sums them.
    The wrapper keeps the source's path, so writers still refuse to overwrite
    it, and :meth:`close` closes the source.
    """

    def __init__(self, btf: BTF, value: float = 0.0):
        super().__init__(path=btf.path, name=btf.name, width=btf.width, height=btf.height,
                         view_dirs=btf.view_dirs, light_dirs=btf.light_dirs,
                         cosine_included=btf.cosine_included, meta=btf.meta)
        self.format = btf.format
        self.source = btf
        self.value = float(value)
        self.replaced: dict = {}

    def _read_view(self, i):
        t = self.source._read_view(i)
        bad = ~dr.isfinite(t.array)
        n = int(dr.count(bad)[0]) if dr.width(t.array) else 0
        self.replaced[i] = n
        if n:
            t = C.TensorXf(dr.select(bad, self.value, t.array), shape=tuple(t.shape))
        return t

    @property
    def total_replaced(self) -> int:
        return sum(self.replaced.values())

    def report(self) -> str:
        """One line for the command-line tools."""
        n = self.total_replaced
        if not n:
            return f"--sanitize: no NaN or Inf values in the {len(self.replaced)} view(s) read"
        views = sum(1 for v in self.replaced.values() if v)
        return (f"--sanitize: replaced {n} NaN or Inf value(s) by {self.value:g} "
                f"in {views} of {self.n_views} view(s)")

    def close(self):
        self.source.close()
