"""Kind ``pca``: per-view PCA (mean and K eigen-images, K weights per light).

Its header (:func:`pca_header`), view blocks (:func:`pca_block`) and
:class:`PCAKind`, which reads them.
"""

from __future__ import annotations

import struct

import drjit as dr

from .. import compute as C
from .. import limits as L
from .base import Kind, _u8, base_header


class PCAKind(Kind):
    """``pca``: per view a mean and K eigen-images (8 bit) with K weights per light
    (tabulated light functions, interpolated barycentrically between the lights)."""

    name = "pca"

    def parse(self, h):
        hw = self.width * self.height
        k = L.check_int(self.path, "components", h["components"], 0, self.n_lights)
        self.components = k
        super().parse(h)
        what = f"{k + 1} eigen-images of {hw} texels"
        L.check_elements(self.path, what, (k + 1) * hw * 3)
        L.check_alloc(self.path, what + " (float32)", (k + 1) * hw * 12)

    def block_size(self):
        return self.block_bytes(self.components, self.n_lights, self.width * self.height)

    @staticmethod
    def block_bytes(components: int, n_lights: int, texels: int) -> int:
        """Bytes of a view block: u32 K, K+1 scales and biases, the weights, the images."""
        k = components
        return 4 + 8 * (k + 1) + 4 * n_lights * k + (k + 1) * texels * 3

    def n_basis_planes(self):
        return self.components + 1, 3

    def _scale_bias(self, blob):
        (k,) = struct.unpack_from("<I", blob, 0)
        return (k, struct.unpack_from(f"<{k + 1}f", blob, 4),
                struct.unpack_from(f"<{k + 1}f", blob, 4 + 4 * (k + 1)))

    def weights(self, blob) -> list:
        """The per-light weights of a payload, flat ``[light][K]``."""
        (k,) = struct.unpack_from("<I", blob, 0)
        return list(struct.unpack_from(f"<{self.n_lights * k}f", blob, 4 + 8 * (k + 1)))

    def _weights_at(self, W, lights):
        """Weights [n, K] at ``lights``: exact at measured lights, else interpolated
        barycentrically over the Delaunay triangulation of the measured lights (the
        interpolation the ``pwt`` plugin uses)."""
        k = self.components
        rows = self._table_rows(lights, k, [W[j * k + c] for c in range(k)
                                            for j in range(self.n_lights)], k)
        return C.tensor([x for r in rows for x in r], (len(lights), k))

    def eval_view(self, i, blob, lights):
        hw3 = self.height * self.width * 3
        k, sc, bi = self._scale_bias(blob)
        if k != self.components:
            raise ValueError(f"block has {k} components, header says {self.components}")
        off = 4 + 8 * (k + 1)
        W = struct.unpack_from(f"<{self.n_lights * k}f", blob, off)
        off += 4 * self.n_lights * k
        raw = _u8(blob, off)
        j = dr.arange(C.UInt32, (k + 1) * hw3) // hw3
        img = raw * dr.gather(C.Float, C.Float(sc), j) + dr.gather(C.Float, C.Float(bi), j)
        n = len(lights)
        mean = dr.gather(C.Float, img, dr.arange(C.UInt32, n * hw3) % hw3)
        if k == 0:
            return C.TensorXf(mean, shape=(n, self.height, self.width, 3))
        E = C.TensorXf(dr.gather(C.Float, img, hw3 + dr.arange(C.UInt32, k * hw3)),
                       shape=(k, hw3))
        y = dr.matmul(self._weights_at(W, lights), E)
        return C.TensorXf(y.array + mean, shape=(n, self.height, self.width, 3))

    def view_planes(self, i):
        """Mean + K eigen-images, u8 [K+1][row][column][rgb] with scale/bias per image."""
        hw = self.width * self.height
        blob = self.payload(i)
        k, sc, bi = self._scale_bias(blob)
        off = 4 + 8 * (k + 1) + 4 * self.n_lights * k
        raw = _u8(blob, off, (k + 1) * hw * 3)
        p = dr.arange(C.UInt32, (k + 1) * 3 * hw)                       # [K+1][3][hw]
        j = p // (3 * hw)
        r = p - j * (3 * hw)
        ch = r // hw
        t = r - ch * hw
        v = dr.gather(C.Float, raw, (j * hw + t) * 3 + ch)
        out = v * dr.gather(C.Float, C.Float(sc), j) + dr.gather(C.Float, C.Float(bi), j)
        return C.TensorXf(out, shape=(3 * (k + 1), self.height, self.width))

    def light_factors(self, i):
        """The mean (1), then the eigen-images' weights, at each measured light."""
        k, nl = self.components, self.n_lights
        w = self.weights(self.payload(i))
        return C.tensor([1.0 if c == 0 else w[l * k + c - 1] for l in range(nl)
                         for c in range(k + 1)], (nl, k + 1))

    def tabulated_functions(self, i):
        """The per-light weights of the eigen-images."""
        return self.components, self.weights(self.payload(i))

    def render_basis(self, u, v):
        import mitsuba as mi
        return [mi.Float(1.0)]                          # the mean image


# -- writing ------------------------------------------------------------------------
def pca_header(*, name, width, height, view_dirs, light_dirs, components,
               cosine_included=True, meta=None, sampling=None):
    """Header of a per-view ``pca`` file with ``components`` eigen-images per view."""
    h = base_header("pca", name, width, height, view_dirs, light_dirs, cosine_included, meta,
                    sampling)
    h.update({"components": int(components), "codec": "none",
              "layout": "u32 K, f32 scale[K+1], f32 bias[K+1], f32 weights[light][K], "
                        "u8 images[K+1][row][column][rgb] (image 0 = mean)"})
    return h


def pca_block(scales, biases, weights, image_bytes: bytes) -> bytes:
    """One PCA view block; ``weights`` is a flat list [light][K]."""
    k = len(scales) - 1
    return (struct.pack("<I", k) + struct.pack(f"<{k + 1}f", *scales)
            + struct.pack(f"<{k + 1}f", *biases) + struct.pack(f"<{len(weights)}f", *weights)
            + bytes(image_bytes))
