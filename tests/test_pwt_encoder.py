"""encoder.pwt.encoder: the encoder's state, and view subsets (the rate control's sample)."""

import pytest

from conftest import analysed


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
