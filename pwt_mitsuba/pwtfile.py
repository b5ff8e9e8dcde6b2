"""The ``.pwt`` file: compressed BTFs (Polynomial Wavelet Trees, PTM, per-view PCA).

This is the one module that reads and writes ``.pwt`` files; the Mitsuba
plugin loads them through it without the encoder.  The byte layout is
documented in ``docs/format.md``; in short (little-endian)::

    8 bytes   magic b"PWTFILE\\x00"
    u32       format version (VERSION)
    u32       header length N
    N bytes   header, zlib-compressed UTF-8 JSON: kind, sizes, direction tables, wavelet,
              depth, light basis, quantisation, codec
    u32       CRC-32 of the header bytes
    V x       view table entry: u64 offset, u64 stored length, u32 CRC-32
    u32       CRC-32 of the view table
    ...       one block per view (its codec is named in the header)

Kinds:

* ``pwt``      -- per view: wavelet packet tree of the light-basis coefficient
  images; per (subband, colour channel) a light basis -- a polynomial degree,
  or (format version 2) the first k of the view's tabulated principal light
  functions; coefficients quantised with a per-subband step, zig-zag integers
  in byte planes, LZMA2;
* ``ptm-rgb``  -- Malzbender PTM, 6 bytes per texel and channel (18 B/texel);
* ``ptm-lrgb`` -- luminance PTM + RGB (9 B/texel);
* ``pca``      -- per-view PCA: mean + K eigen-images (8 bit) and K weights per light.

:func:`open_pwt` returns a :class:`PWTBTF` (a :class:`~pwt_mitsuba.btf.BTF`)
whose ``view(i)`` decodes view ``i`` at the measured lights, and whose
:meth:`PWTBTF.eval_view` evaluates it at any light directions.

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.directions import Directions
>>> d = Directions.from_rings(((0.0, 1, 0.0), (40.0, 5, 0.0)))
>>> hdr = ptm_header(name="grey", width=2, height=2, view_dirs=d, light_dirs=d, kind="ptm-rgb")
>>> blk = ptm_block([0.0] * 5 + [1.0 / 255], [0] * 6, bytes([0, 0, 0, 0, 0, 128] * 12))
>>> p = os.path.join(tempfile.mkdtemp(), "g.pwt")
>>> _ = write_pwt(p, hdr, [blk] * len(d))
>>> b = open_pwt(p)
>>> round(float(b.view(3).array[0]), 4), b.kind
(0.502, 'ptm-rgb')
"""

from __future__ import annotations

import json
import lzma
import math
import os
import struct
import zlib

import drjit as dr

from . import compute as C
from . import limits as L
from .atomic import protect_input
from .btf import BTF
from .container import ContainerReader, write_container
from .directions import Directions
from .errors import BTFError
from .formats.registry import Format, register
from .kinds import (
    KINDS,
    LZMA_FILTERS,
    OPPONENT,
    PCA_SCALE,
    PTMLRGBKind,
    PTMRGBKind,
    PWTKind,
    kind_class,
    monomial_exponents,
    monomial_rows,
    n_monomials,
    ptm_rows,
)

__all__ = ["MAGIC", "VERSION", "KINDS", "PWTBTF", "open_pwt", "write_pwt", "header_bytes", "pwt_header",
           "ptm_header", "pca_header", "ptm_block", "pca_block", "pwt_block",
           "pwt_payload", "quantise_functions", "tabulated_basis", "n_monomials", "monomial_exponents", "monomial_rows", "ptm_rows",
           "OPPONENT", "LZMA_FILTERS", "PCA_SCALE"]

MAGIC = b"PWTFILE\x00"
#: newest format version; version 1 ``pwt`` blocks have no tabulated light bases
VERSION = 2

# the light bases (n_monomials, monomial_exponents, monomial_rows, ptm_rows), OPPONENT,
# LZMA_FILTERS, PCA_SCALE and KINDS live in :mod:`pwt_mitsuba.kinds`; they are
# re-exported here


# -- headers and blocks (writers) -------------------------------------------------
def _base_header(kind, name, width, height, view_dirs, light_dirs, cosine_included, meta,
                 sampling=None):
    h = {"kind": kind, "name": name, "width": int(width), "height": int(height),
         "channels": 3, "view_dirs": view_dirs.to_json(), "light_dirs": light_dirs.to_json(),
         "cosine_included": bool(cosine_included), "meta": dict(meta or {})}
    if sampling is not None:
        # the light-sampling table of the raw data (pwt_mitsuba.sampling.SamplingTable)
        h["sampling"] = sampling.to_json()
    return h


def pwt_header(*, name, width, height, view_dirs, light_dirs, wavelet, depth, max_degree,
               basis, shells, step, subband_scale, bits, pca_max=0, basis_mode=None,
               cosine_included=True, meta=None, sampling=None):
    """Header of a ``pwt`` file.

    ``basis`` is the n_monomials(max_degree) x n_basis matrix T (list of rows)
    such that the light basis functions are ``monomial_rows(dirs) @ T``;
    ``shells[d]`` is the number of basis functions of degree d;
    coefficient ``q`` of subband ``s`` decodes to ``q * step * subband_scale[s]``;
    ``pca_max`` is the most tabulated (principal) light functions a view stores;
    ``basis_mode`` records the encoder's ``--basis`` (informative);
    ``sampling`` (every kind) is the :class:`~pwt_mitsuba.sampling.SamplingTable` of
    the raw data, for ``sampling="btf"``.
    """
    h = _base_header("pwt", name, width, height, view_dirs, light_dirs, cosine_included, meta,
                     sampling)
    h.update({"wavelet": wavelet, "depth": int(depth), "max_degree": int(max_degree),
              "light_coords": "paraboloid", "colour": "opponent",
              "basis": [[float(x) for x in r] for r in basis], "shells": [int(s) for s in shells],
              "step": float(step), "subband_scale": [float(x) for x in subband_scale],
              "bits": int(bits), "codec": "lzma2-raw",
              "light_bases": ["poly", "pca"] if pca_max else ["poly"],
              "pca_max": int(pca_max), "pca_scale": PCA_SCALE,
              "basis_mode": basis_mode or ("auto" if pca_max else "poly"),
              "pca_functions": "int16 / pca_scale, then modified Gram-Schmidt (twice, "
                               "float64) over the measured lights",
              "pca_interp": "barycentric over the Delaunay triangulation of the measured "
                            "lights in paraboloid coordinates, clamped onto its hull",
              "layout": "block = degrees int8[subband][channel] (-1: not polynomial), "
                        "pca u8[subband][channel] (k > 0: the view's first k tabulated "
                        "functions), u8 K, int16 functions[K][light], then zig-zag integers "
                        "as bits/8 byte planes in [subband][channel][basis][row][column] "
                        "order"})
    return h


def ptm_header(*, name, width, height, view_dirs, light_dirs, kind="ptm-rgb",
               cosine_included=True, meta=None, sampling=None):
    """Header of a ``ptm-rgb`` / ``ptm-lrgb`` file."""
    spec = {c.name: c for c in (PTMRGBKind, PTMLRGBKind)}.get(kind)
    if spec is None:
        raise BTFError(None, f"unknown PTM kind {kind!r}")
    h = _base_header(kind, name, width, height, view_dirs, light_dirs, cosine_included, meta,
                     sampling)
    h.update({"light_coords": "ptm-xy", "codec": "none", "layout": spec.layout})
    return h


def pca_header(*, name, width, height, view_dirs, light_dirs, components,
               cosine_included=True, meta=None, sampling=None):
    """Header of a per-view ``pca`` file with ``components`` eigen-images per view."""
    h = _base_header("pca", name, width, height, view_dirs, light_dirs, cosine_included, meta,
                     sampling)
    h.update({"components": int(components), "codec": "none",
              "layout": "u32 K, f32 scale[K+1], f32 bias[K+1], f32 weights[light][K], "
                        "u8 images[K+1][row][column][rgb] (image 0 = mean)"})
    return h


def ptm_block(scales, biases, coeff_bytes: bytes, rgb_scale=None, rgb_bytes: bytes = b"") -> bytes:
    """One PTM view block (``ptm-lrgb`` when ``rgb_scale`` is given)."""
    out = struct.pack("<6f6i", *[float(s) for s in scales], *[int(b) for b in biases])
    if rgb_scale is not None:
        out += struct.pack("<f", float(rgb_scale))
    return out + bytes(coeff_bytes) + bytes(rgb_bytes)


def pca_block(scales, biases, weights, image_bytes: bytes) -> bytes:
    """One PCA view block; ``weights`` is a flat list [light][K]."""
    k = len(scales) - 1
    return (struct.pack("<I", k) + struct.pack(f"<{k + 1}f", *scales)
            + struct.pack(f"<{k + 1}f", *biases) + struct.pack(f"<{len(weights)}f", *weights)
            + bytes(image_bytes))


def quantise_functions(functions) -> list:
    """Tabulated light functions as stored: int16 values (lists of ints)."""
    return [[max(-32767, min(32767, int(round(x * PCA_SCALE)))) for x in f] for f in functions]


def tabulated_basis(stored, scale: float = PCA_SCALE) -> list:
    """The light functions a file's int16 values define: dequantised, then made
    orthonormal over the measured lights by modified Gram-Schmidt (run twice,
    in double precision; a function dependent on the previous ones becomes 0).

    Encoder and decoder both call this on the same stored integers, so they use
    bit-identical functions; Gram-Schmidt keeps nesting (the first t functions
    span what the first t stored ones span), which the per-subband prefixes
    rely on.

    >>> b = tabulated_basis([[32767, 0, 0], [16384, 16384, 0]])
    >>> [[round(x, 6) for x in f] for f in b]
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    """
    from .linalg import orthonormalize
    return orthonormalize([[v / scale for v in f] for f in stored], tol=1e-6)


def pwt_payload(degrees, planes: bytes, pca=None, functions=()) -> bytes:
    """The uncompressed payload of a version-2 PWT view block.

    ``degrees`` and ``pca`` are per (subband, channel) lists (``pca[g] > 0``
    needs ``degrees[g] == -1``), ``functions`` the view's K tabulated light
    functions as K lists of n_lights int16 values (:func:`quantise_functions`;
    they decode through :func:`tabulated_basis`).
    """
    if isinstance(degrees, (bytes, bytearray)):          # raw int8 table
        degrees = struct.unpack(f"<{len(degrees)}b", bytes(degrees))
    degrees = list(degrees)
    pca = [0] * len(degrees) if pca is None else list(pca)
    k = len(functions)
    if k > 255:
        raise BTFError(None, f"{k} tabulated light functions (at most 255)")
    vals = [int(x) for f in functions for x in f]
    return (struct.pack(f"<{len(degrees)}b", *degrees) + struct.pack(f"<{len(pca)}B", *pca)
            + struct.pack("<B", k) + struct.pack(f"<{len(vals)}h", *vals) + bytes(planes))


def pwt_block(degrees, planes: bytes, pca=None, functions=()) -> bytes:
    """One PWT view block: LZMA2 raw stream of :func:`pwt_payload`."""
    return lzma.compress(pwt_payload(degrees, planes, pca, functions), format=lzma.FORMAT_RAW,
                         filters=LZMA_FILTERS)


def header_bytes(header: dict) -> bytes:
    """The stored form of a header: zlib-compressed UTF-8 JSON."""
    return zlib.compress(json.dumps(header, sort_keys=True).encode("utf-8"), 9)


def write_pwt(path, header: dict, blocks, *, inputs=()) -> int:
    """Write a ``.pwt`` file from a header and an iterable of per-view blocks.

    Blocks are consumed one at a time (streaming).  Returns the file size in
    bytes.  The file appears only when complete.
    """
    if header.get("kind") not in KINDS:
        raise BTFError(path, f"unknown .pwt kind {header.get('kind')!r}")
    hbytes = header_bytes(header)
    return write_container(path, MAGIC, VERSION, hbytes, blocks,
                           len(header["view_dirs"]["theta"]), inputs=inputs)


# -- reader -----------------------------------------------------------------------
class PWTBTF(BTF):
    """A compressed BTF read from a ``.pwt`` file (any kind)."""

    format = "pwt"

    def __init__(self, path):
        self._c = ContainerReader(path, MAGIC, VERSION, ".pwt file")
        self.bytes_on_disk = self._c.size
        try:
            self._parse(self._c.path, self._c.header_bytes)
        except BaseException:
            self._c.close()
            raise

    def _parse(self, path, hbytes):
        # the header's size is not stored: bound it by MAX_HEADER_BYTES (a zlib bomb
        # stops there), its nesting by MAX_JSON_DEPTH, then type-check every field used
        h = L.load_json(path, "header", L.zlib_bounded(path, "header", hbytes))
        if not isinstance(h, dict):
            raise BTFError(path, f"header must be a JSON object, not {type(h).__name__}")
        kind = h.get("kind")
        spec_class = kind_class(path, kind)
        for key in ("width", "height", "view_dirs", "light_dirs"):
            if key not in h:
                raise BTFError(path, f"header has no field {key}")
        width = L.check_int(path, "width", h["width"], 1, 1 << 31)
        height = L.check_int(path, "height", h["height"], 1, 1 << 31)
        name, meta = h.get("name", "pwt"), h.get("meta", {})
        cos_inc = h.get("cosine_included", True)
        if not isinstance(name, str) or not isinstance(meta, dict) or \
                not isinstance(cos_inc, bool):
            raise BTFError(path, "header is malformed: field name must be a string, meta an "
                                 "object, cosine_included true or false")
        views, lights = L.json_direction_tables(path, h)
        super().__init__(path=path, name=name, width=width, height=height,
                         view_dirs=views, light_dirs=lights, cosine_included=cos_inc,
                         meta=dict(meta))
        self.header = h
        self.kind = kind
        L.check_view(path, self.n_lights, width, height)
        self.spec = spec_class(path, self._c.version, self.n_lights, width, height)
        try:
            self.spec.parse(h)
        except BTFError as e:
            raise BTFError(path, e.problem) from None
        except (ValueError, KeyError, TypeError, IndexError, OverflowError) as e:
            raise BTFError(path, f"{kind} header is malformed ({e!r})") from None
        self._c.read_table(self.n_views)
        self._basis_cache = {}
        self._tab_cache = {}
        self._last_block = None
        self._dmap = None

    def sampling_table(self):
        """The header's light-sampling table (:class:`~pwt_mitsuba.sampling.SamplingTable`,
        computed by the encoder from the raw data), or None in files written without
        one; a malformed table is a :class:`BTFError`."""
        obj = self.header.get("sampling")
        if obj is None:
            return None
        from .sampling import SamplingTable
        return SamplingTable.from_json(self.path, obj, self.n_views, self.n_lights)

    def __getattr__(self, name):
        # the kind's header fields (depth, basis, components, ...) read as the file's own
        spec = self.__dict__.get("spec")
        if spec is None or name.startswith("__"):
            raise AttributeError(name)
        try:
            return getattr(spec, name)
        except AttributeError:
            raise AttributeError(f"{type(self).__name__} of kind {self.kind!r} has no "
                                 f"attribute {name!r}") from None

    def light_map(self):
        """The :class:`~pwt_mitsuba.dirmap.DirectionMap` of the measured lights (cached)."""
        if self._dmap is None:
            from .dirmap import DirectionMap
            self._dmap = DirectionMap(self.light_dirs)
        return self._dmap

    def _interp_rows(self, lights: Directions):
        """Barycentric weights of ``lights`` over the measured ones: list of (idx, w)."""
        if lights.same_as(self.light_dirs):
            return [((j, j, j), (1.0, 0.0, 0.0)) for j in range(self.n_lights)]
        return self.light_map().weights(lights.paraboloid())

    # -- raw blocks -----------------------------------------------------------
    def _block(self, i):
        """View ``i``'s block (decompressed), checked; the last one is kept, since the
        tables, functions and coefficients of a view are usually read one after another."""
        if self._last_block is not None and self._last_block[0] == i:
            return self._last_block[1]
        blob = self.spec.check_block(i, self._c.block(i))
        self._last_block = (i, blob)
        return blob

    # -- light basis ------------------------------------------------------------
    def _poly_rows(self, dirs: Directions) -> list:
        """The file's polynomial (or PTM) basis at ``dirs``: host rows (cached)."""
        key = (dirs.theta, dirs.phi)
        rows = self._basis_cache.get(key)
        if rows is None:
            rows = self.spec.poly_rows(dirs)
            if len(self._basis_cache) > 8:
                self._basis_cache.clear()
            self._basis_cache[key] = rows
        return rows

    def _table_rows(self, dirs: Directions, k: int, funcs, width: int) -> list:
        """Tabulated functions (flat [k][light]) interpolated at ``dirs``, padded to ``width``."""
        L = self.n_lights
        return [[math.fsum(wj * funcs[t * L + j] for j, wj in zip(idx, w)) if t < k else 0.0
                 for t in range(width)] for idx, w in self._interp_rows(dirs)]

    def light_matrix(self, dirs: Directions, view: int | None = None, _tables=None):
        """[n_dirs, n_basis] tensor: the stored light basis evaluated at ``dirs``.

        For a ``pwt`` file with tabulated light functions and a ``view``, the
        matrix is ``[n_dirs, n_funcs]``: the polynomials, then the view's
        ``pca_max`` tabulated functions interpolated barycentrically (zero
        columns past the view's own count).
        """
        rows = self.spec.light_rows(self, dirs, view, _tables)
        return C.tensor([x for r in rows for x in r], (len(dirs), len(rows[0])))

    # -- decoding ---------------------------------------------------------------
    def _read_view(self, i):
        return self.eval_view(i, self.light_dirs)

    def eval_view(self, i: int, lights: Directions):
        """View ``i`` evaluated at any light directions: tensor [len(lights), H, W, 3].

        PWT and PTM evaluate their polynomials; tabulated light functions (per-view
        PCA weights, and PWT's principal light functions) are interpolated
        barycentrically over the Delaunay triangulation of the measured lights in
        paraboloid space, clamped onto its hull (as the ``pwt`` plugin does).
        """
        i = self._view_index(i)
        blob = self._block(i)
        try:
            return self.spec.eval_view(self, i, blob, lights)
        except BTFError:
            raise
        except (struct.error, ValueError, IndexError) as e:
            raise BTFError(self.path, f"view {i} block is malformed ({e})") from None

    def coefficients(self, i: int):
        """PWT only: dequantised coefficient images of view ``i``.

        Returns a tensor ``[n_funcs, 3, H, W]`` in the opponent colour space
        (``OPPONENT``), one image per light basis function: the ``n_basis``
        polynomials, then the ``pca_max`` tabulated functions of the view.
        """
        self._pwt_only("coefficients()")
        return self._pwt_coefficients(i, self._block(i))

    def _pwt_only(self, what):
        if not isinstance(self.spec, PWTKind):
            raise BTFError(self.path, f"{what} needs a pwt file, this is {self.kind}")

    def _pwt_tables(self, i, blob):
        """Parse a ``pwt`` block's tables: (degrees, pca counts, K, functions, body)."""
        ns = 4 ** self.depth
        n3 = ns * 3
        if len(blob) < n3:
            raise BTFError(self.path, f"view {i} block is too short for its degree table")
        degs = struct.unpack(f"<{n3}b", blob[:n3])
        if self._c.version < 2:
            return degs, (0,) * n3, 0, (), blob[n3:]
        if len(blob) < 2 * n3 + 1:
            raise BTFError(self.path, f"view {i} block is too short for its basis tables")
        pca = struct.unpack(f"<{n3}B", blob[n3:2 * n3])
        (k,) = struct.unpack_from("<B", blob, 2 * n3)
        off = 2 * n3 + 1
        L = self.n_lights
        if k > self.pca_max:
            raise BTFError(self.path, f"view {i} stores {k} tabulated light functions, the "
                                      f"header allows {self.pca_max}")
        if len(blob) < off + 2 * k * L:
            raise BTFError(self.path, f"view {i} block is too short for its {k} tabulated "
                                      f"light functions")
        key = (i, blob[off:off + 2 * k * L])
        funcs = self._tab_cache.get(key)
        if funcs is None:
            raw = struct.unpack_from(f"<{k * L}h", blob, off)
            basis = tabulated_basis([raw[t * L:(t + 1) * L] for t in range(k)], self.pca_scale)
            funcs = tuple(x for f in basis for x in f)
            if len(self._tab_cache) > 256:
                self._tab_cache.clear()
            self._tab_cache[key] = funcs
        for g in range(n3):
            if pca[g] and (pca[g] > k or degs[g] != -1):
                raise BTFError(self.path, f"view {i} subband {g // 3} channel {g % 3} uses "
                                          f"{pca[g]} tabulated functions (view has {k}) with "
                                          f"degree {degs[g]}")
        return degs, pca, k, funcs, blob[off + 2 * k * L:]

    def degrees(self, i: int) -> list:
        """PWT only: degree per (subband, channel) of view ``i`` (-1 = not polynomial)."""
        return [int(d) for d in self._pwt_tables(i, self._block(i))[0]]

    def bases(self, i: int) -> list:
        """PWT only: the light basis of each (subband, channel) of view ``i``.

        A list in [subband][channel] order of ``"poly<d>"`` (polynomials up to
        degree d), ``"pca<k>"`` (the view's first k tabulated functions) or
        ``"pruned"``.
        """
        degs, pca, _, _, _ = self._pwt_tables(i, self._block(i))
        return [f"pca{p}" if p else (f"poly{d}" if d >= 0 else "pruned")
                for d, p in zip(degs, pca)]

    def pca_functions(self, i: int):
        """PWT only: ``(k, values)``: view ``i``'s tabulated light functions, flat [k][light]."""
        _, _, k, funcs, _ = self._pwt_tables(i, self._block(i))
        return k, funcs

    def _band_ids(self, i, degs, pca) -> list:
        """Stored bands of view ``i`` in storage order: ``(k * 3 + ch) * ns + s`` for
        light function k, opponent channel ch and subband s (degrees checked)."""
        ns = 4 ** self.depth
        band_ids = []
        for s in range(ns):
            for ch in range(3):
                d = degs[s * 3 + ch]
                if not -1 <= d <= self.max_degree:
                    raise BTFError(self.path, f"view {i} has degree {d} outside "
                                              f"[-1, {self.max_degree}]")
                if pca[s * 3 + ch]:
                    ks = range(self.n_basis, self.n_basis + pca[s * 3 + ch])
                else:
                    ks = range(self.cum[d + 1] if d >= 0 else 0)
                for k in ks:
                    band_ids.append((k * 3 + ch) * ns + s)
        return band_ids

    def stored_bands(self, i: int) -> list:
        """PWT only: ``(plane, subband)`` of every band view ``i`` stores, in storage
        order; plane ``k * 3 + ch`` is light function k in opponent channel ch, subband
        an index into :func:`pwt_mitsuba.wavelets.subband_paths`."""
        self._pwt_only("stored_bands()")
        degs, pca, _, _, _ = self._pwt_tables(i, self._block(i))
        ns = 4 ** self.depth
        return [divmod(b, ns) for b in self._band_ids(i, degs, pca)]

    def _pwt_quantised(self, i, blob):
        """Parse a ``pwt`` block's coefficients: ``(band ids, q)``.

        ``band ids`` (see :meth:`_band_ids`) are in storage order; ``q`` (``Int32``,
        one ``hw`` run per band, or ``None`` when no band is stored) the quantised values.
        """
        import numpy as np
        hw = (self.height >> self.depth) * (self.width >> self.depth)
        degs, pca, _, _, body = self._pwt_tables(i, blob)
        band_ids = self._band_ids(i, degs, pca)
        nb = (self.bits + 7) // 8
        n = len(band_ids) * hw
        if len(body) != n * nb:
            raise BTFError(self.path, f"view {i} holds {len(body)} coefficient bytes, "
                                      f"expected {n * nb}")
        if n == 0:
            return band_ids, None
        planes = np.frombuffer(body, dtype=np.uint8).reshape(nb, n)
        u = np.zeros(n, dtype=np.uint32)
        for b in range(nb):
            u |= planes[b].astype(np.uint32) << np.uint32(8 * b)
        uz = C.UInt32(u)
        return band_ids, C.Int32(uz >> 1) ^ (-C.Int32(uz & 1))

    def nonzero_planes(self, i: int) -> list:
        """PWT only: the coefficient planes ``k * 3 + ch`` (light function k, opponent
        channel ch) of view ``i`` with a non-zero quantised coefficient, sorted.

        The wavelet synthesis is invertible, so these are exactly the non-zero planes
        of :meth:`coefficients`, found without reconstructing them.
        """
        self._pwt_only("nonzero_planes()")
        band_ids, q = self._pwt_quantised(i, self._block(i))
        if q is None:
            return []
        ns = 4 ** self.depth
        hw = (self.height >> self.depth) * (self.width >> self.depth)
        m = dr.block_reduce(dr.ReduceOp.Max, dr.abs(q), hw)       # per stored band
        nz = [x > 0 for x in C.to_numpy(m, "int32").tolist()]
        return sorted({band_ids[j] // ns for j, z in enumerate(nz) if z})

    def _pwt_coefficients(self, i, blob):
        from . import wavelets
        ns = 4 ** self.depth
        h, w = self.height >> self.depth, self.width >> self.depth
        hw = h * w
        band_ids, q = self._pwt_quantised(i, blob)
        total = self.n_funcs * 3 * ns * hw
        flat = dr.zeros(C.Float, total)
        if q is not None:
            n = len(band_ids) * hw
            scale = C.Float([self.step * x for x in self.subband_scale])
            bid = C.UInt32(band_ids)
            p = dr.arange(C.UInt32, n)
            j = p // hw
            b_of = dr.gather(C.UInt32, bid, j)
            val = C.Float(q) * dr.gather(C.Float, scale, b_of % ns)
            dr.scatter(flat, val, b_of * hw + (p - j * hw))
        coeffs = C.TensorXf(flat, shape=(self.n_funcs * 3, ns, h, w, 1))
        img = wavelets.wp_reconstruct(coeffs, self.wavelet)
        return C.TensorXf(img.array, shape=(self.n_funcs, 3, self.height, self.width))

    def summary(self) -> dict:
        s = super().summary()
        s.update({"kind": self.kind, "bytes": self.bytes_on_disk})
        s.update(self.spec.summary_fields(self._c.version))
        return s

    def close(self):
        self._c.close()


def open_pwt(path) -> PWTBTF:
    """Open a ``.pwt`` file (any kind) as a BTF, registered as an input of this process
    (:func:`pwt_mitsuba.atomic.protect_input`): no later output may overwrite it."""
    btf = PWTBTF(path)
    protect_input(path)
    return btf


register(Format(
    name="pwt",
    extensions=(".pwt",),
    sniff=lambda path, head: head is not None and head.startswith(MAGIC),
    open=open_pwt,
    write=None,
    description="compressed BTF: Polynomial Wavelet Tree, PTM or per-view PCA (pwt-encode)",
))
