"""The light-basis protocol: what every stage of the PWT encoder asks of a basis.

A *light basis* is a family of light functions that a band group (view,
subband, opponent channel) may use; its *choices* are nested: choice ``c``
keeps the first :meth:`LightBasis.n_kept` ``(c)`` of the basis's stored
functions, and :attr:`LightBasis.none` keeps none.  A subclass is the basis
(class attributes: names, flags, the per-group choice table) and an instance
is one encoding's (its size, the functions over the BTF's light table).

Two roles, by :attr:`LightBasis.tabulated`:

* the **base** (the first registered basis, closed form, shared by every
  view): its functions at the measured lights are orthonormal
  (:meth:`LightBasis.at_lights`) and start the span ``U`` in which the
  encoder measures every error;
* **tabulated** bases: per-view functions found from the views
  (:meth:`LightBasis.batch_functions`), stored in each view's block (their
  bytes are charged per view), completed against the span so far
  (:mod:`encoder.pwt.span`).

What a basis contributes, by stage: options (:meth:`~LightBasis.plan`,
:meth:`~LightBasis.resolve`, the ``pwt-encode`` flag), the allocation's
candidates (:meth:`~LightBasis.candidates`, :meth:`~LightBasis.kept_count`),
the rate model's table bytes (:attr:`~LightBasis.value_bytes`,
:attr:`~LightBasis.group_table_bytes`), the file (:meth:`~LightBasis.header_fields`,
:meth:`~LightBasis.payload_fields`) and the report.
"""

from __future__ import annotations

from typing import ClassVar

__all__ = ["LightBasis"]


class LightBasis:
    """One light basis of one encoding (see the module docstring)."""

    #: ``--basis NAME``, the header's ``basis_mode``, the report's ``basis_use`` key
    name: ClassVar[str]
    #: in messages ("polynomials or principal functions")
    label: ClassVar[str]
    #: in ``pwt-encode``'s summary line ("12 polynomial, ...")
    count_label: ClassVar[str]
    #: the keyword of its size (``encode_pwt``, ``PWTEncoder``, the report) and its flag
    option: ClassVar[str]
    flag: ClassVar[str]
    #: argparse ``type``, default and help of :attr:`flag`
    cli_type: ClassVar[type] = str
    cli_default: ClassVar[object] = None
    cli_help: ClassVar[str] = ""
    #: the ``encode_pwt`` default of :attr:`option`
    default: ClassVar[object] = None
    #: the ``plane_limit`` report key of its per-channel caps
    caps_key: ClassVar[str]
    #: the per-group choice "this basis is not used"
    none: ClassVar[int]
    #: per-view functions stored in each view's block (else: the closed-form base)
    tabulated: ClassVar[bool] = False
    #: estimated LZMA bytes per stored table value (tabulated bases)
    value_bytes: ClassVar[float] = 0.0

    def use_coder(self, coder: str) -> None:
        """Adapt to the entropy coder ``coder`` (``--coder``; default: nothing)."""

    def __init__(self, btf, size: int, selected: bool):
        self.btf = btf
        self.size = int(size)            # the checked value of ``option``
        self.selected = selected         # band groups may choose it (--basis)

    # -- options ----------------------------------------------------------------------
    @classmethod
    def from_cli(cls, value):
        """The flag's parsed value as :attr:`option` takes it (``ValueError``: say why)."""
        return value

    @classmethod
    def plan(cls, btf, value, target, selected: bool) -> tuple:
        """``(value, report)``: ``encode_pwt``'s default of :attr:`option` for ``target``,
        chosen before the encoder starts, and the report entries it adds."""
        return value, {}

    @classmethod
    def resolve(cls, btf, value, selected: bool) -> int:
        """The checked size (errors name :attr:`flag`); an unselected basis gets its
        smallest (the base still fits its constant)."""
        raise NotImplementedError

    @classmethod
    def options_from_header(cls, header: dict) -> dict:
        """``{option: value}`` that re-encodes like a file's header (``pwt-eval --holdout``)."""
        raise NotImplementedError

    # -- functions and choices ----------------------------------------------------------
    @property
    def n_stored(self) -> int:
        """Light functions a view may keep coefficients of (0: the basis is absent)."""
        raise NotImplementedError

    def candidates(self) -> list:
        """``[(choice, n_kept), ...]`` the allocation weighs, by increasing ``n_kept``."""
        raise NotImplementedError

    def n_kept(self, choice: int) -> int:
        """Functions choice ``choice`` keeps (0 for :attr:`none`)."""
        raise NotImplementedError

    def kept_count(self, choices):
        """:meth:`n_kept` of an ``Int32`` array of choices, as an ``Int32`` array."""
        raise NotImplementedError

    def histogram_key(self, choice: int) -> str:
        """The report's ``degree_histogram`` key of a used choice."""
        raise NotImplementedError

    def at_lights(self) -> list:
        """The base: its functions at the measured lights, ``n_lights`` rows of
        :attr:`n_stored` (orthonormal columns)."""
        raise NotImplementedError

    def batch_functions(self, ys) -> tuple:
        """A tabulated basis: ``(V, tables)`` of a batch of views ``ys``: ``V`` their
        functions as the decoder sees them, a float64 tensor ``[views, n_lights, n_stored]``
        (orthonormal columns, nested), and per view the tables the block stores."""
        raise NotImplementedError

    # -- rate model ---------------------------------------------------------------------
    @property
    def group_table_bytes(self) -> float:
        """Bytes per band group of the view block's choice table (LZMA)."""
        raise NotImplementedError

    @property
    def values_per_function(self) -> int:
        """Table values a view stores per function (tabulated bases)."""
        return 0

    # -- the file and the report --------------------------------------------------------
    def header_fields(self) -> dict:
        """Keywords of :func:`pwt_mitsuba.kinds.pwt_header`."""
        raise NotImplementedError

    def payload_fields(self, choices: list, tables: list) -> dict:
        """Keywords of :func:`pwt_mitsuba.kinds.pwt_payload` for one view: its
        per-group ``choices`` and the tables it stores (tabulated bases)."""
        raise NotImplementedError

    def size_text(self) -> str:
        """The fit this basis adds, in messages ("degree-6 polynomials")."""
        raise NotImplementedError

    def alone_text(self) -> str:
        """The fit when no other basis is present ("degree-6 polynomial fit")."""
        return f"fit by {self.size_text()}"
