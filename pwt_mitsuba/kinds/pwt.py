"""Kind ``pwt``: Polynomial Wavelet Trees (see ``docs/format.md``).

Its header (:func:`pwt_header`), view blocks (:func:`pwt_payload`, :func:`pwt_block`),
the tabulated light functions' stored form (:func:`quantise_functions`,
:func:`tabulated_basis`), the order of the stored bands (:func:`band_order`, which the
encoder uses too) and :class:`PWTKind`, which reads them.
"""

from __future__ import annotations

import lzma
import math
import struct

import drjit as dr

from .. import compute as C
from .. import limits as L
from ..errors import BTFError
from . import rangecode
from .base import Kind, base_header, monomial_exponents, monomial_rows, n_monomials

#: tabulated light functions are stored as int16 = round(value * PCA_SCALE)
PCA_SCALE = 32767.0

#: orthonormal opponent colour transform (rows: luminance, red-blue, green-magenta)
OPPONENT = ((1 / math.sqrt(3), 1 / math.sqrt(3), 1 / math.sqrt(3)),
            (1 / math.sqrt(2), 0.0, -1 / math.sqrt(2)),
            (1 / math.sqrt(6), -2 / math.sqrt(6), 1 / math.sqrt(6)))

#: the LZMA2 raw stream settings of ``pwt`` view blocks
LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 6, "lc": 0, "lp": 0, "pb": 0}]
#: the header's ``codec``: the whole payload LZMA2-coded (byte planes), or
#: :data:`RANGE_CODEC` (tables LZMA2-coded, coefficients range coded)
LZMA_CODEC = "lzma2-raw"
#: the largest coefficient magnitude a header may imply (float32's largest, with a margin
#: for the rounding of ``step * subband_scale`` to float32)
FLOAT32_BOUND = 3.0e38
RANGE_CODEC = rangecode.CODEC
CODECS = (LZMA_CODEC,) + rangecode.CODECS


# -- writing ------------------------------------------------------------------------
def pwt_header(*, name, width, height, view_dirs, light_dirs, wavelet, depth, max_degree,
               basis, shells, step, subband_scale, bits, pca_max=0, basis_mode=None,
               cosine_included=True, meta=None, sampling=None, render=None, codec=LZMA_CODEC,
               pca_scale=PCA_SCALE):
    """Header of a ``pwt`` file.

    ``basis`` is the n_monomials(max_degree) x n_basis matrix T (list of rows)
    such that the light basis functions are ``monomial_rows(dirs) @ T``;
    ``shells[d]`` is the number of basis functions of degree d;
    coefficient ``q`` of subband ``s`` decodes to ``q * step * subband_scale[s]``;
    ``pca_max`` is the most tabulated (principal) light functions a view stores;
    ``basis_mode`` records the encoder's ``--basis`` (informative);
    ``sampling`` (every kind) is the :class:`~pwt_mitsuba.sampling.SamplingTable` of
    the raw data, for ``sampling="btf"``; ``render`` (every kind) the render store the
    encoder chose (:func:`pwt_mitsuba.principal.render_field`); ``codec`` one of
    :data:`CODECS` (how the view blocks are coded); ``pca_scale`` the tabulated functions'
    scale (:func:`quantise_functions`).
    """
    if codec not in CODECS:
        raise ValueError(f"unknown codec {codec!r}")
    h = base_header("pwt", name, width, height, view_dirs, light_dirs, cosine_included, meta,
                    sampling, render)
    h.update({"wavelet": wavelet, "depth": int(depth), "max_degree": int(max_degree),
              "light_coords": "paraboloid", "colour": "opponent",
              "basis": [[float(x) for x in r] for r in basis], "shells": [int(s) for s in shells],
              "step": float(step), "subband_scale": [float(x) for x in subband_scale],
              "bits": int(bits), "codec": codec,
              "light_bases": ["poly", "pca"] if pca_max else ["poly"],
              "pca_max": int(pca_max), "pca_scale": float(pca_scale),
              "basis_mode": basis_mode or ("auto" if pca_max else "poly"),
              "pca_functions": "int16 / pca_scale, then modified Gram-Schmidt (twice, "
                               "float64) over the measured lights",
              "pca_interp": "barycentric over the Delaunay triangulation of the measured "
                            "lights in paraboloid coordinates, clamped onto its hull",
              "layout": "block = degrees int8[subband][channel] (-1: not polynomial), "
                        "pca u8[subband][channel] (k > 0: the view's first k tabulated "
                        "functions), u8 K, int16 functions[K][light], then zig-zag integers "
                        "as bits/8 byte planes in [subband][channel][basis][row][column] "
                        "order" if codec == LZMA_CODEC else
                        "block = u32 T, T bytes of LZMA2 (degrees int8[subband][channel], pca "
                        "u8[subband][channel], u8 K, int16 functions[K][light], per stored "
                        "band u8 scale index, per stored band u32 zig-zag median), then "
                        "the range coder's u32 words (per-band discretised Laplace models)"})
    return h


def quantise_functions(functions, scale=PCA_SCALE) -> list:
    """Tabulated light functions as stored: int16 values ``round(value * scale)`` (lists
    of ints); ``scale`` one number, or one per function.

    The decoder normalises every function (:func:`tabulated_basis`), so a function's
    stored scale sets only its precision: the encoder may give each its own.

    >>> quantise_functions([[0.5, -0.25], [0.5, -0.25]], [4.0, 100.0])
    [[2, -1], [50, -25]]
    """
    scales = ([float(scale)] * len(functions) if isinstance(scale, (int, float))
              else [float(x) for x in scale])
    return [[max(-32767, min(32767, int(round(x * sc)))) for x in f]
            for f, sc in zip(functions, scales)]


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
    from ..linalg import orthonormalize
    return orthonormalize([[v / scale for v in f] for f in stored], tol=1e-6)


def pwt_payload(degrees, planes: bytes, pca=None, functions=()) -> bytes:
    """The uncompressed payload of a version-2 PWT view block.

    ``degrees`` and ``pca`` are per (subband, channel) lists (``pca[g] > 0``
    needs ``degrees[g] == -1``), ``functions`` the view's K tabulated light
    functions as K lists of n_lights int16 values (:func:`quantise_functions`;
    they decode through :func:`tabulated_basis`), ``planes`` the byte planes of
    the bands of :func:`band_order`.
    """
    vals = [int(x) for f in functions for x in f]
    return (_tables_head(degrees, pca, len(functions)) + struct.pack(f"<{len(vals)}h", *vals)
            + bytes(planes))


def _tables_head(degrees, pca, k: int) -> bytes:
    """Items 1-2 of a view's tables (the degree and count tables) and ``u8 K``."""
    if isinstance(degrees, (bytes, bytearray)):          # raw int8 table
        degrees = struct.unpack(f"<{len(degrees)}b", bytes(degrees))
    degrees = list(degrees)
    pca = [0] * len(degrees) if pca is None else list(pca)
    if k > 255:
        raise BTFError(None, f"{k} tabulated light functions (at most 255)")
    return (struct.pack(f"<{len(degrees)}b", *degrees) + struct.pack(f"<{len(pca)}B", *pca)
            + struct.pack("<B", k))


def pwt_block(degrees, planes: bytes, pca=None, functions=()) -> bytes:
    """One PWT view block: LZMA2 raw stream of :func:`pwt_payload`."""
    return lzma.compress(pwt_payload(degrees, planes, pca, functions), format=lzma.FORMAT_RAW,
                         filters=LZMA_FILTERS)


def range_block(degrees, q, shape, pca=None, functions=(), compress=None) -> bytes:
    """One range-coded PWT view block (codec :data:`RANGE_CODEC`, ``range-laplace-v2``):
    ``q`` the stored bands' integers (``[bands, h * w]``, :func:`band_order`; ``shape`` =
    ``(h, w)``, a subband's rows and columns), the tables as :func:`pwt_payload`'s;
    ``compress`` the LZMA2 raw compressor of the tables (default: :data:`LZMA_FILTERS`;
    any settings :data:`LZMA_FILTERS` decodes).

    The block is ``u32 T``, ``T`` bytes of LZMA2 tables (the degree and count tables,
    ``u8 K``, the functions' and then the bands' side tables of
    :func:`~pwt_mitsuba.kinds.rangecode.encode_bands`), ``u32 F``, ``F`` bytes of the
    functions' range-coded words (``K`` rows of ``n_lights``), then the bands' words.
    """
    import numpy as np
    side, words = rangecode.encode_bands(q, *shape)
    funcs = np.asarray([list(f) for f in functions], dtype=np.int64)
    k = len(funcs)
    head = _tables_head(degrees, pca, k)
    fside, fwords = rangecode.encode_bands(funcs, 1, funcs.shape[1]) if k else (b"", b"")
    tables = head + fside + side
    t = (compress(tables) if compress is not None else
         lzma.compress(tables, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS))
    return struct.pack("<I", len(t)) + t + struct.pack("<I", len(fwords)) + fwords + words


def band_order(n_subbands: int, cum, first_tabulated: int, degrees, counts) -> list:
    """The bands a view stores, in storage order (subband, channel, light function).

    Band ``(k * 3 + ch) * n_subbands + s`` is light function k in opponent channel
    ch of subband s.  Subband s, channel ch (entry ``g = s * 3 + ch`` of ``degrees``
    and ``counts``) stores the tabulated functions ``first_tabulated ..
    first_tabulated + counts[g] - 1`` when ``counts[g] > 0``, else the polynomials
    ``0 .. cum[d + 1] - 1`` of degree ``d = degrees[g]`` (none for -1).  The file
    numbers its functions with ``first_tabulated`` = ``n_basis``.

    >>> band_order(1, [0, 1, 3], 3, [1, -1, 0], [0, 2, 0])
    [0, 3, 6, 10, 13, 2]
    """
    out = []
    for s in range(n_subbands):
        for ch in range(3):
            d, t = degrees[s * 3 + ch], counts[s * 3 + ch]
            ks = (range(first_tabulated, first_tabulated + t) if t else
                  range(cum[d + 1] if d >= 0 else 0))
            for k in ks:
                out.append((k * 3 + ch) * n_subbands + s)
    return out


# -- reading ------------------------------------------------------------------------
def _colour_to_rgb(opp, n, hw):
    """[n, 3 (opponent), hw] flat -> [n, hw, 3] RGB flat."""
    p = dr.arange(C.UInt32, n * hw * 3)
    c = p % 3
    q = p // 3
    k = q // hw
    t = q - k * hw
    out = C.Float(0.0)
    for j in range(3):
        v = dr.gather(C.Float, opp, (k * 3 + j) * hw + t)
        w = dr.select(c == 0, OPPONENT[j][0], dr.select(c == 1, OPPONENT[j][1], OPPONENT[j][2]))
        out = out + w * v
    return out


class PWTKind(Kind):
    """``pwt``: wavelet packet trees of light-basis coefficient images (LZMA2 blocks);
    polynomials in paraboloid light coordinates, opponent colour, and (version 2) a
    view's tabulated principal light functions."""

    name = "pwt"
    #: a band's values are its integers (``|q| <= 2**bits``) times the header's finite
    #: ``step * subband_scale``, bounded below float32's largest at parse
    finite_bands = True

    def parse(self, h):
        self._tab_cache = {}
        self._parse_basis(h)
        self._parse_sizes()

    def _parse_basis(self, h):
        """The header's wavelet, depth, polynomial basis, quantisation and tabulated
        functions' fields."""
        path = self.path

        def num(key, default=None):
            if key not in h and default is not None:
                return float(default)
            return L.check_number(path, key, h[key])

        self.codec = h.get("codec", LZMA_CODEC)
        if self.codec not in CODECS:
            raise ValueError(f"codec {self.codec!r} is not one of {', '.join(CODECS)}")
        self.wavelet = h["wavelet"]
        if not isinstance(self.wavelet, str):
            raise ValueError(f"wavelet must be a string, not {self.wavelet!r}")
        # before anything computes 4 ** depth or 1 << depth
        self.depth = L.check_int(path, "depth", h["depth"], 0, 30)
        self.max_degree = L.check_int(path, "max_degree", h["max_degree"], 0, 64)
        if not isinstance(h["basis"], list) or not isinstance(h["shells"], list) or \
                not isinstance(h["subband_scale"], list) or \
                not all(isinstance(r, list) for r in h["basis"]):
            raise ValueError("basis, shells and subband_scale must be lists")
        self.shells = [L.check_int(path, f"shells[{d}]", x, 0, n_monomials(d) - n_monomials(d - 1))
                       for d, x in enumerate(h["shells"])]
        self.basis = [[L.check_number(path, f"basis[{t}][{k}]", x) for k, x in enumerate(r)]
                      for t, r in enumerate(h["basis"])]
        self.step = num("step")
        self.subband_scale = [L.check_number(path, f"subband_scale[{s}]", x)
                              for s, x in enumerate(h["subband_scale"])]
        self.bits = L.check_int(path, "bits", h["bits"], 1, 32)
        self.n_basis = sum(self.shells)
        pmax = min(255, self.n_lights)
        self.pca_max = L.check_int(path, "pca_max", h.get("pca_max", 0), 0, pmax) \
            if self.version >= 2 else 0
        self.pca_scale = num("pca_scale", PCA_SCALE)
        if not (math.isfinite(self.pca_scale) and self.pca_scale > 0):
            raise ValueError(f"pca_scale {self.pca_scale} is not positive")
        if not math.isfinite(self.step):
            raise ValueError(f"step {self.step} is not finite")
        big = max((abs(self.step * x) for x in self.subband_scale), default=0.0)
        if not big * 2.0 ** self.bits < FLOAT32_BOUND:
            raise ValueError(f"step x subband_scale (up to {big:g}) x 2^{self.bits} exceeds "
                             f"float32: the coefficients would not be finite")

    def _parse_sizes(self):
        """The sizes the fields imply, checked against each other and the limits."""
        from .. import wavelets
        path, hw = self.path, self.width * self.height
        self.n_funcs = self.n_basis + self.pca_max
        wavelets.check_shape(self.height, self.width, self.depth)
        ns = 4 ** self.depth
        if len(self.subband_scale) != ns:
            raise ValueError(f"{len(self.subband_scale)} subband scales for {ns} subbands")
        if len(self.shells) != self.max_degree + 1:
            raise ValueError("shells do not match max_degree")
        if len(self.basis) != n_monomials(self.max_degree) or \
                any(len(r) != self.n_basis for r in self.basis):
            raise ValueError("basis matrix does not match max_degree and shells")
        what = f"{self.n_funcs} x 3 coefficient images of {hw} texels"
        L.check_elements(path, what, self.n_funcs * 3 * hw)
        L.check_alloc(path, what + " (float32)", self.n_funcs * 3 * hw * 4)
        self.cum = [0]
        for s in self.shells:
            self.cum.append(self.cum[-1] + s)
        # the largest payload a view block may decompress to (every band stored); range
        # coded: the largest tables part (its coefficients are decoded in quantised())
        per_band = (rangecode.SIDE_BYTES_PER_BAND if self.codec in rangecode.CODECS else
                    (self.bits + 7) // 8 * (hw // ns))
        self.max_payload = (2 * 3 * ns + 1 + 2 * self.pca_max * self.n_lights
                            + per_band * self.n_funcs * 3 * ns)
        self.render_wavelet = self.wavelet
        self.exponents = monomial_exponents(self.max_degree)

    # -- reading ahead ---------------------------------------------------------------
    #: payloads decompressed ahead of :meth:`payload` (:meth:`read_ahead`)
    AHEAD = 3

    def read_ahead(self, views) -> None:
        """Decompress the payloads of ``views`` (the order :meth:`payload` will ask for
        them, repeats allowed) in a background thread, :data:`AHEAD` views ahead:
        Python's ``lzma`` releases the GIL, so the decompression overlaps the caller's
        work.  The blocks are read from the file here (in the caller's thread), only
        the decompression runs beside it; a bad block raises when its payload is asked
        for.  ``None`` stops it (and drops what was read ahead)."""
        old = getattr(self, "_ahead", None)
        if old is not None:
            old["pool"].shutdown(wait=True, cancel_futures=True)
        self._ahead = None
        if views is None:
            return
        from concurrent.futures import ThreadPoolExecutor
        self._ahead = {"pool": ThreadPoolExecutor(max_workers=1), "order": list(views),
                       "next": 0, "pending": []}
        self._submit()

    def _submit(self):
        """Keep :data:`AHEAD` payloads of the read-ahead order in flight."""
        a = self._ahead
        while len(a["pending"]) < self.AHEAD and a["next"] < len(a["order"]):
            i = a["order"][a["next"]]
            a["next"] += 1
            a["pending"].append((i, a["pool"].submit(self.check_block, i, self._blocks(i))))

    def payload(self, i: int) -> bytes:
        """:meth:`Kind.payload`, from the read-ahead (:meth:`read_ahead`) when it is the
        next view there."""
        a = getattr(self, "_ahead", None)
        if (a is None or not a["pending"] or a["pending"][0][0] != i
                or (self._last is not None and self._last[0] == i)):
            return super().payload(i)
        _, fut = a["pending"].pop(0)
        blob = fut.result()
        self._last = (i, blob)
        self._submit()
        return blob

    def check_block(self, i, blob):
        """The payload of view ``i``'s block; range coded: its decompressed tables then
        the range coder's words (decoded by :meth:`quantised`)."""
        if self.codec == LZMA_CODEC:
            return L.lzma_bounded(self.path, f"view {i} block", blob, self.max_payload,
                                  format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)
        if len(blob) < 4:
            raise BTFError(self.path, f"view {i} block is too short for its table length")
        (t,) = struct.unpack_from("<I", blob)
        if t > len(blob) - 4:
            raise BTFError(self.path, f"view {i} block's tables ({t} bytes) overrun the block "
                                      f"({len(blob)} bytes)")
        tables = L.lzma_bounded(self.path, f"view {i} block's tables", blob[4:4 + t],
                                self.max_payload, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)
        if self.codec == rangecode.CODEC_V1:
            return tables + blob[4 + t:]
        return self._range_functions(i, tables, blob[4 + t:])

    def _range_functions(self, i, tables, rest):
        """A ``range-laplace-v2`` block's payload as v1's (:meth:`check_block`): its range-
        coded functions decoded to the ``int16`` values v1 stores in the tables."""
        import numpy as np
        n3 = 3 * 4 ** self.depth
        k, nl = self._function_count(i, tables, n3), self.n_lights
        fs = 2 * n3 + 1 + rangecode.SIDE_BYTES_PER_BAND * k
        if len(tables) < fs:
            raise BTFError(self.path, f"view {i} block is too short for the tables of its "
                                      f"{k} tabulated light functions")
        if len(rest) < 4:
            raise BTFError(self.path, f"view {i} block is too short for its functions' "
                                      f"length")
        (f,) = struct.unpack_from("<I", rest)
        if f > len(rest) - 4:
            raise BTFError(self.path, f"view {i} block's functions ({f} bytes) overrun the "
                                      f"block ({len(rest) + 4} bytes after the tables)")
        try:
            vals = rangecode.decode_bands(tables[2 * n3 + 1:fs], rest[4:4 + f], k, 1, nl,
                                          32767) if k else np.zeros(0, np.int32)
        except rangecode.StreamError as e:
            raise BTFError(self.path, f"view {i} functions: {e}") from None
        return (tables[:2 * n3 + 1] + vals.astype("<i2").tobytes() + tables[fs:]
                + rest[4 + f:])

    def _function_count(self, i, blob, n3) -> int:
        """The ``u8 K`` after a version-2 payload's degree and count tables (``n3``
        entries each), checked against the header's ``pca_max``."""
        if len(blob) < 2 * n3 + 1:
            raise BTFError(self.path, f"view {i} block is too short for its basis tables")
        k = blob[2 * n3]
        if k > self.pca_max:
            raise BTFError(self.path, f"view {i} stores {k} tabulated light functions, the "
                                      f"header allows {self.pca_max}")
        return k

    # -- the light basis ---------------------------------------------------------
    def poly_rows(self, dirs):
        A = monomial_rows(dirs, self.max_degree)
        T = self.basis
        return [[math.fsum(a[t] * T[t][k] for t in range(len(a)))
                 for k in range(self.n_basis)] for a in A]

    def light_rows(self, dirs, view=None, tables=None):
        """The polynomials, then (with a ``view``) the view's ``pca_max`` tabulated
        functions interpolated barycentrically (zero columns past the view's own count);
        ``tables`` = ``(k, functions)`` when the caller has them."""
        rows = self._poly_rows(dirs)
        if view is not None and self.pca_max:
            k, funcs = tables if tables is not None else self.pca_functions(view)
            extra = self._table_rows(dirs, k, funcs, self.pca_max)
            rows = [a + b for a, b in zip(rows, extra)]
        return rows

    # -- the block's tables --------------------------------------------------------
    def tables(self, i, blob):
        """Parse a ``pwt`` payload's tables: (degrees, pca counts, K, functions, body)."""
        ns = 4 ** self.depth
        n3 = ns * 3
        if len(blob) < n3:
            raise BTFError(self.path, f"view {i} block is too short for its degree table")
        degs = struct.unpack(f"<{n3}b", blob[:n3])
        if self.version < 2:
            return degs, (0,) * n3, 0, (), blob[n3:]
        k = self._function_count(i, blob, n3)
        pca = struct.unpack(f"<{n3}B", blob[n3:2 * n3])
        off = 2 * n3 + 1
        nl = self.n_lights
        if len(blob) < off + 2 * k * nl:
            raise BTFError(self.path, f"view {i} block is too short for its {k} tabulated "
                                      f"light functions")
        funcs = self._functions(i, blob, off, k)
        for g in range(n3):
            if pca[g] and (pca[g] > k or degs[g] != -1):
                raise BTFError(self.path, f"view {i} subband {g // 3} channel {g % 3} uses "
                                          f"{pca[g]} tabulated functions (view has {k}) with "
                                          f"degree {degs[g]}")
        return degs, pca, k, funcs, blob[off + 2 * k * nl:]

    def _functions(self, i, blob, off, k):
        """The view's k tabulated functions at ``off`` (:func:`tabulated_basis`; cached)."""
        nl = self.n_lights
        key = (i, blob[off:off + 2 * k * nl])
        funcs = self._tab_cache.get(key)
        if funcs is None:
            raw = struct.unpack_from(f"<{k * nl}h", blob, off)
            basis = tabulated_basis([raw[t * nl:(t + 1) * nl] for t in range(k)],
                                    self.pca_scale)
            funcs = tuple(x for f in basis for x in f)
            if len(self._tab_cache) > 256:
                self._tab_cache.clear()
            self._tab_cache[key] = funcs
        return funcs

    def degrees(self, i: int) -> list:
        """Degree per (subband, channel) of view ``i`` (-1 = not polynomial)."""
        return [int(d) for d in self.tables(i, self.payload(i))[0]]

    def bases(self, i: int) -> list:
        """The light basis of each (subband, channel) of view ``i``.

        A list in [subband][channel] order of ``"poly<d>"`` (polynomials up to
        degree d), ``"pca<k>"`` (the view's first k tabulated functions) or
        ``"pruned"``.
        """
        degs, pca, _, _, _ = self.tables(i, self.payload(i))
        return [f"pca{p}" if p else (f"poly{d}" if d >= 0 else "pruned")
                for d, p in zip(degs, pca)]

    def pca_functions(self, i: int):
        """``(k, values)``: view ``i``'s tabulated light functions, flat [k][light]."""
        _, _, k, funcs, _ = self.tables(i, self.payload(i))
        return k, funcs

    def _band_ids(self, i, degs, pca) -> list:
        """:func:`band_order` of view ``i`` in the file's numbering (degrees checked)."""
        for d in degs:
            if not -1 <= d <= self.max_degree:
                raise BTFError(self.path, f"view {i} has degree {d} outside "
                                          f"[-1, {self.max_degree}]")
        return band_order(4 ** self.depth, self.cum, self.n_basis, degs, pca)

    def stored_bands(self, i: int) -> list:
        """``(plane, subband)`` of every band view ``i`` stores, in storage order;
        plane ``k * 3 + ch`` is light function k in opponent channel ch, subband an
        index into :func:`pwt_mitsuba.wavelets.subband_paths`."""
        degs, pca, _, _, _ = self.tables(i, self.payload(i))
        ns = 4 ** self.depth
        return [divmod(b, ns) for b in self._band_ids(i, degs, pca)]

    # -- the coefficients ----------------------------------------------------------
    def quantised(self, i, blob):
        """Parse a ``pwt`` payload's coefficients: ``(band ids, q)``.

        ``band ids`` (:meth:`_band_ids`) are in storage order; ``q`` (``Int32``, one
        ``hw`` run per band, or ``None`` when no band is stored) the quantised values.
        """
        import numpy as np
        hw = (self.height >> self.depth) * (self.width >> self.depth)
        degs, pca, _, _, body = self.tables(i, blob)
        band_ids = self._band_ids(i, degs, pca)
        n = len(band_ids) * hw
        if self.codec in rangecode.CODECS:
            return band_ids, self._range_decode(i, body, len(band_ids))
        nb = (self.bits + 7) // 8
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

    def _range_decode(self, i, body, n_bands):
        """The ``Int32`` integers of a range-coded body (``None``: no band stored)."""
        version = 1 if self.codec == rangecode.CODEC_V1 else 2
        side = rangecode.side_bytes(version) * n_bands
        if len(body) < side:
            raise BTFError(self.path, f"view {i} block is too short for the tables of its "
                                      f"{n_bands} stored bands")
        try:
            q = rangecode.decode_bands(body[:side], body[side:], n_bands,
                                       self.height >> self.depth, self.width >> self.depth,
                                       (1 << (self.bits + 1)) - 1, version)
        except rangecode.StreamError as e:
            raise BTFError(self.path, f"view {i}: {e}") from None
        return C.Int32(q) if n_bands else None

    def nonzero_planes(self, i: int) -> list:
        """The coefficient planes ``k * 3 + ch`` (light function k, opponent channel ch)
        of view ``i`` with a non-zero quantised coefficient, sorted.

        The wavelet synthesis is invertible, so these are exactly the non-zero planes
        of :meth:`coefficients`, found without reconstructing them.
        """
        band_ids, q = self.quantised(i, self.payload(i))
        if q is None:
            return []
        ns = 4 ** self.depth
        hw = (self.height >> self.depth) * (self.width >> self.depth)
        m = dr.block_reduce(dr.ReduceOp.Max, dr.abs(q), hw)       # per stored band
        nz = [x > 0 for x in C.to_numpy(m, "int32").tolist()]
        return sorted({band_ids[j] // ns for j, z in enumerate(nz) if z})

    def bands(self, i: int, blob=None):
        """The bands view ``i`` (payload ``blob``, default its own) stores, dequantised:
        ``(band ids, values)``, the ids ``plane * 4**depth + subband`` in storage order
        and ``values`` (``C.Float``, one ``(H >> depth) * (W >> depth)`` run per band;
        ``None`` when no band is stored)."""
        blob = self.payload(i) if blob is None else blob
        ns = 4 ** self.depth
        hw = (self.height >> self.depth) * (self.width >> self.depth)
        band_ids, q = self.quantised(i, blob)
        if q is None:
            return band_ids, None
        scale = C.Float([self.step * x for x in self.subband_scale])
        j = dr.arange(C.UInt32, len(band_ids) * hw) // hw
        return band_ids, C.Float(q) * dr.gather(C.Float, scale,
                                                dr.gather(C.UInt32, C.UInt32(band_ids), j) % ns)

    def packets(self, i: int, blob=None, held: list | None = None):
        """Dequantised wavelet packets of view ``i`` (payload ``blob``, default its own):
        a tensor ``[n_funcs * 3, 4**depth, H >> depth, W >> depth, 1]``, zero in the
        subbands the view does not store (``held``, when given, receives the stored
        band ids); :meth:`coefficients` is their synthesis, :meth:`bands` the bands it
        stores."""
        ns = 4 ** self.depth
        h, w = self.height >> self.depth, self.width >> self.depth
        hw = h * w
        band_ids, val = self.bands(i, blob)
        if held is not None:
            held.extend(band_ids)
        flat = dr.zeros(C.Float, self.n_funcs * 3 * ns * hw)
        if val is not None:
            p = dr.arange(C.UInt32, len(band_ids) * hw)
            j = p // hw
            dr.scatter(flat, val, dr.gather(C.UInt32, C.UInt32(band_ids), j) * hw + (p - j * hw))
        return C.TensorXf(flat, shape=(self.n_funcs * 3, ns, h, w, 1))

    def coefficients(self, i: int, blob=None):
        """Dequantised coefficient images of view ``i`` (payload ``blob``, default its own).

        Returns a tensor ``[n_funcs, 3, H, W]`` in the opponent colour space
        (:data:`OPPONENT`), one image per light basis function: the ``n_basis``
        polynomials, then the ``pca_max`` tabulated functions of the view.
        """
        from .. import wavelets
        img = wavelets.wp_reconstruct(self.packets(i, blob), self.wavelet)
        return C.TensorXf(img.array, shape=(self.n_funcs, 3, self.height, self.width))

    # -- decoding ------------------------------------------------------------------
    def eval_view(self, i, blob, lights):
        c = self.coefficients(i, blob)
        hw = self.height * self.width
        _, _, k, funcs, _ = self.tables(i, blob)
        Q = self.light_matrix(lights, i, (k, funcs))                    # [n, n_funcs]
        flat = C.TensorXf(c.array, shape=(self.n_funcs, 3 * hw))
        y = dr.matmul(Q, flat)                                          # [n, 3*hw] opponent
        rgb = _colour_to_rgb(y.array, len(lights), hw)
        return C.TensorXf(rgb, shape=(len(lights), self.height, self.width, 3))

    def n_basis_planes(self):
        return self.n_funcs, 3

    def view_planes(self, i):
        c = self.coefficients(i)                                        # [nb, 3, H, W]
        return C.TensorXf(c.array, shape=(3 * self.n_funcs, self.height, self.width))

    def view_bands(self, i):
        """:meth:`view_packets` as the stored bands alone: ``(values, wavelet, band ids,
        (4**depth, H >> depth, W >> depth))`` (:meth:`bands`)."""
        ids, val = self.bands(i)
        return val, self.wavelet, ids, (4 ** self.depth, self.height >> self.depth,
                                        self.width >> self.depth)

    def view_packets(self, i):
        held = []
        t = self.packets(i, held=held)
        return t, self.wavelet, held

    def tabulated_functions(self, i):
        """The view's principal light functions, padded with zeros to ``pca_max``."""
        if not self.pca_max:
            return 0, []
        k, funcs = self.pca_functions(i)
        K, nl = self.pca_max, self.n_lights
        return K, [funcs[t * nl + l] if t < k else 0.0 for l in range(nl) for t in range(K)]

    def summary_fields(self):
        return {"wavelet": self.wavelet, "depth": self.depth, "max_degree": self.max_degree,
                "bits": self.bits, "pca_max": self.pca_max, "format_version": self.version,
                "codec": self.codec}

    # -- render side ---------------------------------------------------------------
    def check_render(self, path):
        flat = [float(c) for row in self.basis for c in row]
        if flat and not C.all_finite(C.tensor(flat, (len(flat),))):
            raise BTFError(path, "the light basis (orthonormalisation "
                                 "matrix) has non-finite (NaN/Inf) entries")

    def render_basis(self, u, v):
        """The polynomials ``monomials(u, v) @ T`` (zero entries of T skipped)."""
        import mitsuba as mi
        powu, powv = [mi.Float(1.0)], [mi.Float(1.0)]
        dmax = max(i + j for i, j in self.exponents)
        for _ in range(dmax):
            powu.append(powu[-1] * u)
            powv.append(powv[-1] * v)
        mono = [powu[i] * powv[j] for i, j in self.exponents]
        out = []
        for k in range(self.n_basis):
            acc = mi.Float(0.0)
            for t, m in enumerate(mono):
                c = self.basis[t][k]
                if c != 0.0:
                    acc = dr.fma(m, c, acc)
            out.append(acc)
        return out

    def to_rgb(self, acc):
        return [OPPONENT[0][ch] * acc[0] + OPPONENT[1][ch] * acc[1]
                + OPPONENT[2][ch] * acc[2] for ch in range(3)]
