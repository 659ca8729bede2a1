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
