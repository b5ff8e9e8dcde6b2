"""encoder.pwt.encoder: the encoder's state, and view subsets (the rate control's sample)."""

import math

import pytest

from conftest import analysed
from encoder.pwt.allocation import PlaneCaps, used_caps
from encoder.pwt.bases import BASES, LightBasis
from pwt_mitsuba import compute as C
from pwt_mitsuba import linalg


def test_a_subset_of_views_has_the_full_model_of_those_views():
    enc = analysed(basis="auto", pca_components=3)
    views = [0, 2, 5]
    sub = enc.subset(views)
    try:
        delta = enc.analysis.max_scaled_coefficient / 30.0
        full, part = enc.choose(delta, 1.0), sub.choose(delta, 1.0)
        assert part.stored_per_view["pca"] == [full.stored_per_view["pca"][v] for v in views]
        assert part.bytes_per_view == pytest.approx([full.bytes_per_view[v] for v in views],
                                                    rel=1e-6)
        # the same blocks as the full encoder's for those views
        blocks = enc.encode_all(delta, 1.0, views=views, exact=False).blocks
        assert sub.encode_all(delta, 1.0, exact=False).blocks == blocks
    finally:
        sub.close()
        enc.close()


def test_layout_names_the_band_counts():
    enc = analysed(basis="auto", pca_components=3)
    lay = enc.layout
    (n_principal,) = lay.n_tabulated
    assert n_principal == 3 and lay.n_subbands == 4
    assert lay.n_span == lay.n_base + 3 and lay.n_functions == lay.n_base + 6
    assert lay.stored(0) == (0, lay.n_base) and lay.stored(1) == (lay.n_span, 3)
    assert lay.view_elements * enc.btf.n_views == sum(
        enc.store.get(ci).__len__() for ci in range(len(enc.chunks)))
    enc.close()


class _Cosines(LightBasis):
    """A third, tabulated light basis: fixed cosines of the light index (the same for every
    view), for the test below."""

    name, label, count_label, option, flag = "cos", "cosines", "cosine", "cosines", "--cosines"
    cli_type, caps_key, none, tabulated, value_bytes = int, "cos_per_channel", 0, True, 1.6

    @classmethod
    def resolve(cls, btf, value, selected):
        return int(value or 2) if selected else 0

    @property
    def n_stored(self):
        return self.size

    def candidates(self):
        return [(t, t) for t in range(1, self.size + 1)]

    def n_kept(self, choice):
        return choice

    def kept_count(self, choices):
        return choices

    def batch_functions(self, ys):
        L, K, c = ys[0].shape[0], self.size, len(ys)
        cols = linalg.orthonormalize([[math.cos(math.pi * (l + 0.5) * (j + 5) / L)
                                       for l in range(L)] for j in range(K)])
        V = C._mod.TensorXf64(C._mod.Float64([cols[j][l] for l in range(L) for j in range(K)] * c),
                              shape=(c, L, K))
        return V, [[[0] * L] * K for _ in range(c)]

    @property
    def group_table_bytes(self):
        return 0.1 if self.size else 0.0

    @property
    def values_per_function(self):
        return self.btf.n_lights

    def header_fields(self):
        return {}                    # (a real basis adds its fields to the format's header)


def test_a_third_basis_needs_only_its_class_and_registration(monkeypatch):
    """Every encoder stage goes through encoder.pwt.bases: a registered third basis is
    fitted, completed, weighed, capped and measured without other changes (its file
    fields are the format's: not written here)."""
    monkeypatch.setitem(BASES, "cos", _Cosines)
    enc = analysed(basis="auto", pca_components=3, cosines=2)
    sub = enc.subset([1, 4])
    try:
        lay = enc.layout
        assert list(enc.bases) == ["poly", "pca", "cos"] and lay.n_tabulated == (3, 2)
        assert lay.n_span == lay.n_base + 5 and lay.stored(2) == (lay.n_span + 3, 2)
        assert set(enc.analysis.projections) == set(enc.analysis.tables) == {"pca", "cos"}
        delta = enc.analysis.max_scaled_coefficient / 60.0
        free = enc.choose(delta)
        assert set(free.choices) == {"poly", "pca", "cos"}
        assert sub.choose(delta).stored_per_view["cos"] == [free.stored_per_view["cos"][v]
                                                           for v in (1, 4)]
        # the model's distortion and the exact one (every span function's error image)
        exact = enc.encode_all(delta, 1.0, blocks=False).distortion
        assert exact == pytest.approx(free.distortion, rel=0.1)
        # caps of each basis hold, the third's included
        no_cos = PlaneCaps(*used_caps(free).per_basis[:2], (0, 0, 0))
        capped = enc.choose(delta, caps=no_cos)
        assert not C.to_numpy(capped.choices["cos"], "int32").any()
        limit = enc.limit_planes(delta, 6)
        assert limit.summary["planes"] <= 6 and "cos_per_channel" in limit.summary
    finally:
        sub.close()
        enc.close()
