"""The polynomial light basis: graded polynomials in the paraboloid light coordinates.

The base of every encoding (:func:`encoder.fit.polynomial_basis`: orthonormal
over the measured lights, nested by degree, the same for every view, stored
once in the header as the matrix ``T``).  A band group's choice is a degree
``d`` (-1: none), which keeps the ``cum[d + 1]`` functions of degree <= d.
``--basis pca`` still fits the constant (degree 0) for the error bookkeeping
but never stores it.

>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> b = FunctionBTF(lambda i: None, Directions.ubo81(), Directions.ubo81(), 8, 8)
>>> p = Polynomials(b, 2, selected=True)
>>> p.candidates(), p.n_kept(-1), p.histogram_key(2), p.alone_text()
([(0, 1), (1, 3), (2, 6)], 0, '2', 'degree-2 polynomial fit')
"""

from __future__ import annotations

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.errors import BTFError

from ...fit import polynomial_basis
from .base import LightBasis

__all__ = ["Polynomials", "MAX_DEGREE"]

#: the highest ``--max-degree``
MAX_DEGREE = 12


class Polynomials(LightBasis):
    """Polynomials up to degree ``size`` (``--max-degree``)."""

    name = "poly"
    label = "polynomials"
    count_label = "polynomial"
    option = "max_degree"
    flag = "--max-degree"
    cli_default = "auto"
    cli_help = ("highest polynomial degree, or 'auto' (default): the degree that best "
                "predicts held-out lights")
    default = 6
    caps_key = "max_degree_per_channel"
    none = -1

    def __init__(self, btf, size: int, selected: bool):
        super().__init__(btf, size, selected)
        self.basis = polynomial_basis(btf.light_dirs, self.size)
        if self.basis.n_basis > btf.n_lights:
            raise BTFError(btf.path, f"degree {self.size} needs {self.basis.n_basis} basis "
                                     f"functions but there are {btf.n_lights} lights; lower "
                                     f"--max-degree")
        self.cum = tuple(self.basis.cum)

    @classmethod
    def from_cli(cls, value):
        if value == "auto":
            return "auto"
        try:
            return int(value)
        except ValueError:
            raise ValueError(f"--max-degree must be an integer or 'auto', got {value!r}") from None

    @classmethod
    def plan(cls, btf, value, target, selected: bool) -> tuple:
        """``"auto"``: the degree chosen by held-out lights
        (:func:`encoder.degree.select_max_degree`); the report's ``degree_selection``."""
        if value == "auto" and selected:
            from ...degree import select_max_degree
            value, table = select_max_degree(btf)
            return value, {"degree_selection": table}
        return value, {"degree_selection": None}

    @classmethod
    def resolve(cls, btf, value, selected: bool) -> int:
        if not selected:
            value = 0           # the constant is fitted (residual bookkeeping), never stored
        if value < 0 or value > MAX_DEGREE:
            raise BTFError(btf.path, f"--max-degree {value} is out of range [0, {MAX_DEGREE}]")
        return int(value)

    @classmethod
    def options_from_header(cls, header: dict) -> dict:
        return {"max_degree": header["max_degree"]}

    @property
    def n_stored(self) -> int:
        return self.basis.n_basis

    def candidates(self) -> list:
        cum = self.cum
        return [(d, cum[d + 1]) for d in range(self.size + 1) if cum[d + 1] > cum[d]]

    def n_kept(self, choice: int) -> int:
        return self.cum[choice + 1] if choice >= 0 else 0

    def kept_count(self, choices):
        return dr.gather(C.Int32, C.Int32(list(self.cum)), choices + 1)

    def histogram_key(self, choice: int) -> str:
        return str(choice)

    def at_lights(self) -> list:
        return self.basis.Q

    @property
    def group_table_bytes(self) -> float:
        return 0.25                  # the degree table (always in the block)

    def header_fields(self) -> dict:
        T = [[float(f"{x:.12g}") for x in r] for r in self.basis.T]
        return {"max_degree": self.size, "basis": T, "shells": self.basis.shells}

    def payload_fields(self, choices: list, tables: list) -> dict:
        return {"degrees": choices}

    def size_text(self) -> str:
        return f"degree-{self.size} polynomials"

    def alone_text(self) -> str:
        return f"degree-{self.size} polynomial fit"
