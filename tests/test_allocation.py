"""encoder.pwt.allocation: caps passed explicitly, plane counts, the plane budget."""

from pwt_mitsuba import compute as C
from encoder.pwt.allocation import PlaneCaps, channel_maxima, count_planes
from conftest import analysed


def test_plane_caps_count_and_unpack():
    caps = PlaneCaps([2, -1, 0], [0, 3, 0])
    assert count_planes([0, 1, 3, 6], caps) == 6 + 3 + 1
    dcap, tcap = caps
    assert dcap == [2, -1, 0] and tcap == [0, 3, 0]
    assert caps.moved(1, 1, -1) == PlaneCaps((2, -1, 0), (0, 2, 0))
    assert channel_maxima([1, 2, -1, 3], [0, 0, 4, 0]) == PlaneCaps((3, 2, -1), (0, 0, 4))


def test_caps_are_an_argument_not_state():
    enc = analysed(basis="auto", pca_components=3)
    try:
        delta = enc.analysis.max_scaled_coefficient / 30.0
        free = enc.choose(delta)
        limit = enc.limit_planes(delta, 4)
        assert limit.summary["planes"] <= 4 < limit.summary["planes_before"]
        # limit_planes leaves no state behind: the unconstrained choice is unchanged
        again = enc.choose(delta)
        assert again.distortion == free.distortion and again.bytes == free.bytes
        capped = enc.choose(delta, caps=limit.caps)
        used = channel_maxima(C.to_numpy(capped.choices["poly"], "int32").tolist(),
                              C.to_numpy(capped.choices["pca"], "int32").tolist())
        assert enc.planes_of(used) <= 4
        assert capped.distortion >= free.distortion
    finally:
        enc.close()
