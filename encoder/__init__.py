"""pwt-mitsuba's encoder side: BTF input/output, generators, encoders, tools.

The public entry point for BTF data is :func:`open_btf`, which opens any
supported file or folder (UBO2003/ATRIUM zips, UBO2014 ``.btf``, image sets,
the raw-BTF container, ``.pwt``) and returns a :class:`BTF` that decodes one
view at a time.  The readers and writers themselves live in
:mod:`pwt_mitsuba.formats`, because the Mitsuba plugins read the same files
and must not import this package.

Example
-------
>>> import encoder
>>> callable(encoder.open_btf) and callable(encoder.write_btf)
True
"""

from pwt_mitsuba.btf import BTF, FunctionBTF, TensorBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf

__all__ = ["open_btf", "write_btf", "BTF", "FunctionBTF", "TensorBTF", "Directions", "BTFError"]
