"""EventStream construction and host-side validation."""
import jax
import numpy as np
import pytest

from eventvla_jax.events import EventStream, MAX_SPAN_US, stack_streams


def _ev(n=10, seed=0, h=8, w=10):
    rng = np.random.default_rng(seed)
    return dict(
        x=rng.integers(0, w, n), y=rng.integers(0, h, n),
        t_us=np.sort(rng.integers(0, 10_000, n)), p=rng.choice([-1, 1], n),
        height=h, width=w,
    )


def test_from_numpy_pads_and_keeps_absolute_time():
    ev = _ev()
    hour = 3_600_000_000
    ev["t_us"] = ev["t_us"] + hour + 7  # beyond int32: an hour into a recording
    s = EventStream.from_numpy(**ev, capacity=16)
    assert s.capacity == 16 and int(s.num_valid()) == 10
    assert s.x.dtype == np.int32 and s.t.dtype == np.int32 and s.p.dtype == np.int8
    assert s.valid.dtype == bool and not bool(s.valid[10:].any())
    back = s.to_numpy()
    np.testing.assert_array_equal(back["t"], ev["t_us"])  # 1 µs resolution survives
    np.testing.assert_array_equal(back["x"], ev["x"])
    assert s.t0_us == ev["t_us"][0]
    assert s.local_time(ev["t_us"][0] + 5) == 5


def test_polarity_zero_one_mapped():
    ev = _ev()
    ev["p"] = (ev["p"] > 0).astype(np.uint8)
    s = EventStream.from_numpy(**ev)
    np.testing.assert_array_equal(np.asarray(s.p), np.where(ev["p"] == 0, -1, 1))


def test_empty_and_stack_and_pytree():
    s0 = EventStream.empty(8, 10, capacity=4)
    s1 = EventStream.from_numpy(**_ev(4))
    b = stack_streams([s0, s1])
    assert b.x.shape == (2, 4)
    np.testing.assert_array_equal(np.asarray(b.num_valid()), [0, 4])
    leaves, treedef = jax.tree_util.tree_flatten(s1)
    assert len(leaves) == 6
    with pytest.raises(ValueError, match="capacity"):
        stack_streams([s1, EventStream.empty(8, 10, capacity=5)])


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda e: e.update(y=e["y"][:-1]), "mismatched lengths"),
        (lambda e: e.update(x=e["x"] + 0.5), r"x\[0\]=.* not an integer"),
        (lambda e: e.__setitem__("x", np.where(np.arange(10) == 3, 10, e["x"])), r"x\[3\]=10 is outside"),
        (lambda e: e.__setitem__("y", np.where(np.arange(10) == 4, -1, e["y"])), r"y\[4\]=-1 is outside"),
        (lambda e: e.__setitem__("p", np.where(np.arange(10) == 2, 2, e["p"])), r"p\[2\]=2 is not a valid"),
        (lambda e: e.__setitem__("p", np.array([1, -1, 0, 1, 1, 1, 1, 1, 1, 1])), r"p\[2\]=0 mixes"),
        (lambda e: e.__setitem__("t_us", np.where(np.arange(10) == 5, np.nan, e["t_us"].astype(float))), r"t_us\[5\]=nan is not finite"),
        (lambda e: e.__setitem__("t_us", np.array([0, 1, 2, 3, 2, 5, 6, 7, 8, 9])), r"decrease at t_us\[4\]"),
        (lambda e: e.__setitem__("t_us", np.arange(10) + 0.25), r"not an integral number of microseconds"),
        (lambda e: e.__setitem__("t_us", np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, MAX_SPAN_US + 1])), r"t_us\[9\].*read long recordings in windows"),
        (lambda e: e.__setitem__("x", np.zeros((10, 1), int)), "must be 1-D"),
    ],
)
def test_bad_input_raises_naming_index(change, match):
    ev = _ev()
    change(ev)
    with pytest.raises(ValueError, match=match):
        EventStream.from_numpy(**ev)


def test_capacity_too_small_and_bad_sensor():
    with pytest.raises(ValueError, match="capacity 5 is smaller than the event count 10"):
        EventStream.from_numpy(**_ev(), capacity=5)
    ev = _ev()
    ev["height"] = 0
    with pytest.raises(ValueError, match="sensor size"):
        EventStream.from_numpy(**ev)


def test_float_times_that_cannot_be_exact_are_refused():
    ev = _ev()
    ev["t_us"] = (ev["t_us"] + 2**24).astype(np.float32)  # above 2**24 µs float32 steps are 2 µs or more
    with pytest.raises(ValueError, match=r"t_us is float32 .*2\*\*24 µs .*int64"):
        EventStream.from_numpy(**ev)
    ev["t_us"] = np.arange(10, dtype=np.float32) * 1000 + (2**24 - 10_000)  # below: every µs is exact
    assert EventStream.from_numpy(**ev).to_numpy()["t"][-1] == 2**24 - 1000


def test_times_beyond_2_62_microseconds_are_a_value_error():
    ev = _ev()
    ev["t_us"] = ev["t_us"].astype(np.int64) + 2**62
    with pytest.raises(ValueError, match=r"2\*\*62"):
        EventStream.from_numpy(**ev)
    with pytest.raises(ValueError, match=r"2\*\*62"):
        EventStream.empty(8, 10, capacity=4, t0_us=2**62)


def test_structured_arrays_in_any_field_order_round_trip():
    ev = _ev(n=12, seed=3)
    hour = 3_600_000_000
    # Tonic datasets use several layouts: (x, y, t, p) int64, (t, x, y, p) with bool polarity, ...
    layouts = [
        [("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")],
        [("t", "<u8"), ("x", "<u2"), ("y", "<u2"), ("p", "?"), ("extra", "<f4")],
    ]
    for layout in layouts:
        arr = np.zeros(12, dtype=layout)
        arr["x"], arr["y"], arr["t"] = ev["x"], ev["y"], ev["t_us"] + hour
        arr["p"] = ev["p"] > 0
        s = EventStream.from_structured(arr, (ev["width"], ev["height"], 2), capacity=16)
        assert (s.height, s.width, s.capacity, s.t0_us) == (ev["height"], ev["width"], 16, int(arr["t"][0]))
        np.testing.assert_array_equal(s.to_numpy()["p"], ev["p"])
        np.testing.assert_array_equal(s.to_structured(arr.dtype)[["x", "y", "t", "p"]], arr[["x", "y", "t", "p"]])
        out = s.to_structured()
        assert out.dtype.names == ("x", "y", "t", "p")
        np.testing.assert_array_equal(out["p"], (ev["p"] > 0).astype(np.int8))
        np.testing.assert_array_equal(out["t"], ev["t_us"] + hour)
    np.testing.assert_array_equal(
        EventStream.from_structured(arr, (ev["width"], ev["height"])).to_numpy()["x"], ev["x"])


def test_structured_arrays_bad_input_is_named():
    ev = _ev(n=5)
    arr = np.zeros(5, dtype=[("x", int), ("y", int), ("t", int), ("p", int)])
    arr["x"], arr["y"], arr["t"], arr["p"] = ev["x"], ev["y"], ev["t_us"], ev["p"] > 0
    with pytest.raises(ValueError, match=r"lacks field\(s\) \['p'\]"):
        EventStream.from_structured(arr[["x", "y", "t"]], (10, 8))
    with pytest.raises(ValueError, match="expected a structured array"):
        EventStream.from_structured(np.zeros((5, 4)), (10, 8))
    with pytest.raises(ValueError, match=r"\(width, height\) or \(width, height, polarities\)"):
        EventStream.from_structured(arr, (10, 8, 3))
    with pytest.raises(ValueError, match="sensor_size must be"):
        EventStream.from_structured(arr, 10)
    with pytest.raises(ValueError, match=r"x\[\d\]=\d is outside the sensor \(0 <= x < 2\)"):
        EventStream.from_structured(arr, (2, 8))  # Tonic's order: width first
    big = EventStream.from_numpy([40_000], [0], [0], [1], 1, 40_001)
    with pytest.raises(ValueError, match="field 'x' of dtype int16 cannot hold"):
        big.to_structured()
    with pytest.raises(ValueError, match="fields x, y, t, p"):
        big.to_structured(np.int64)
