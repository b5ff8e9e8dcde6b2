"""pwt_mitsuba/btf.py: the in-memory BTF model (sizes, per-view decoding and its checks,
texels, summary, closing) and its helpers on view tensors."""

from __future__ import annotations

import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import (
    BTF,
    FunctionBTF,
    TensorBTF,
    count_nonfinite,
    describe_nonfinite,
    first_nonfinite,
    gather_texels,
)
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError

VIEWS = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))        # 3 views
LIGHTS = Directions.from_rings(((0.0, 1, 0.0), (30.0, 3, 0.0)))       # 4 lights
W, H = 3, 2


def _value(i, l, y, x, c):
    return 1000 * i + 100 * l + 10 * (y * W + x) + c


def _view(i):
    return C.tensor([_value(i, l, y, x, c) for l in range(4) for y in range(H)
                     for x in range(W) for c in range(3)], (4, H, W, 3))


def _btf(fn=_view, **kw):
    return FunctionBTF(fn, VIEWS, LIGHTS, W, H, name="ramp", **kw)


def test_sizes_and_layout():
    b = _btf()
    assert (b.n_views, b.n_lights, b.view_shape) == (3, 4, (4, H, W, 3))
    t = C.to_numpy(b.view(2))
    assert t.shape == (4, H, W, 3)
    assert t[1, 1, 2, 0] == _value(2, 1, 1, 2, 0)    # [light, row, column, channel]
    assert [i for i, _ in b.views()] == [0, 1, 2]
    assert repr(b) == "<FunctionBTF 'ramp' format=memory 3x2 views=3 lights=4>"


def test_view_index_is_checked():
    b = _btf()
    for bad in (-1, 3):
        with pytest.raises(IndexError, match=r"view index .* out of range \[0, 3\)"):
            b.view(bad)
    assert b.view(1.0).shape == (4, H, W, 3)         # an integral index of any type


def test_a_view_of_the_wrong_shape_is_refused():
    b = _btf(lambda i: C.full((4, H, W + 1, 3), 0.0))
    with pytest.raises(BTFError, match=r"view 0 decodes to shape \(4, 2, 4, 3\), expected "
                                       r"\(4, 2, 3, 3\)"):
        b.view(0)


def test_non_finite_values_are_refused_with_where_they_are():
    def fn(i):
        t = C.to_numpy(_view(i)).ravel()
        t[((2 * H + 1) * W + 2) * 3 + 1] = float("inf")   # light 2, row 1, column 2, green
        t[-1] = float("nan")
        return C.tensor(list(t), (4, H, W, 3))
    b = FunctionBTF(fn, VIEWS, LIGHTS, W, H, name="holes")
    with pytest.raises(BTFError) as e:
        b.view(1)
    assert str(e.value) == ("view 1 (theta=45, phi=0) holds 2 NaN or Inf value(s); the first "
                            "at light 2 (theta=30, phi=120), texel x=2, y=1, channel 1")
    t = b.view(1, check_finite=False)                # the caller checks it
    assert (count_nonfinite(t), first_nonfinite(t)) == (2, ((2 * H + 1) * W + 2) * 3 + 1)
    assert describe_nonfinite(b, 1, t) == str(e.value)
    assert (count_nonfinite(_view(0)), first_nonfinite(_view(0))) == (0, None)


def test_texels_and_gather_texels():
    b = _btf()
    idx = [5, 0, 3]                                  # flat y * W + x
    t = C.to_numpy(b.texels(2, idx))
    assert t.shape == (4, 3, 3)
    for l in range(4):
        for j, k in enumerate(idx):
            assert list(t[l, j]) == [_value(2, l, k // W, k % W, c) for c in range(3)]
    assert C.to_numpy(gather_texels(b.view(2), idx)).tolist() == t.tolist()


def test_summary_is_metadata_only():
    calls = []

    def fn(i):
        calls.append(i)
        return _view(i)
    b = _btf(fn, meta={"k": 1}, cosine_included=False)
    s = b.summary()
    assert calls == []
    assert s == {"format": "memory", "name": "ramp", "path": None, "width": W, "height": H,
                 "n_views": 3, "n_lights": 4, "cosine_included": False,
                 "view_dirs": VIEWS.to_json(), "light_dirs": LIGHTS.to_json()}
    assert b.meta == {"k": 1}


def test_empty_image_is_refused():
    with pytest.raises(BTFError, match="image size 0 x 2 is empty"):
        FunctionBTF(_view, VIEWS, LIGHTS, 0, 2)


def test_tensor_btf():
    views = [_view(i) for i in range(3)]
    b = TensorBTF(views, VIEWS, LIGHTS, name="held")
    assert (b.width, b.height, b.name) == (W, H, "held")
    assert C.to_numpy(b.view(1)).tolist() == C.to_numpy(views[1]).tolist()
    with pytest.raises(BTFError, match="2 view tensors for 3 view directions"):
        TensorBTF(views[:2], VIEWS, LIGHTS)


def test_close_on_exit_and_on_collection():
    closed = []

    class Reader(BTF):
        def __init__(self):
            super().__init__(path="r.bin", name="r", width=1, height=1, view_dirs=VIEWS,
                             light_dirs=LIGHTS)

        def _read_view(self, i):
            return C.full((4, 1, 1, 3), 0.5)

        def close(self):
            closed.append(self.name)

    with Reader() as r:
        assert r.path == "r.bin" and r.view(0).shape == (4, 1, 1, 3)
    assert closed == ["r"]
    import gc
    other = Reader()
    other.name = "other"
    del other
    gc.collect()
    assert "other" in closed                         # readers release files when collected
    with pytest.raises(TypeError):
        BTF(path=None, name="x", width=1, height=1, view_dirs=VIEWS, light_dirs=LIGHTS)
