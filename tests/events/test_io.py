"""Tests for eventvla_jax.events.io: round trips, windowed reading, malformed files."""
from __future__ import annotations

import re

import h5py
import numpy as np
import pytest

from eventvla_jax.events import io as eio
from eventvla_jax.events.stream import EventStream

H, W = 24, 32
HOUR_US = 3_600_000_000
T_HOUR = 3_600_000_123  # an hour (and a bit) into a recording: beyond 2**31 µs


def make_events(n, t_first, span_us, seed, dup_burst=0):
    """Sorted synthetic events; t_first is the first timestamp, int64 µs."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(t_first, t_first + span_us, n, dtype=np.int64))
    t[0] = t_first
    if dup_burst:  # many events sharing one timestamp (a burst inside one millisecond)
        i = n // 3
        t = np.sort(np.concatenate([t, np.full(dup_burst, t[i], np.int64)]))
    m = len(t)
    return {
        "x": rng.integers(0, W, m).astype(np.int64),
        "y": rng.integers(0, H, m).astype(np.int64),
        "t": t,
        "p": rng.choice(np.array([-1, 1], np.int8), m),
    }


def assert_same_events(got: dict, ref: dict):
    assert len(got["t"]) == len(ref["t"])
    for k in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(np.asarray(got[k], np.int64), np.asarray(ref[k], np.int64), err_msg=k)


def absolute_times(stream: EventStream) -> np.ndarray:
    v = np.asarray(stream.valid)
    return np.asarray(stream.t, np.int64)[v] + stream.t0_us


def ref_slice(ev, a, b):
    lo, hi = np.searchsorted(ev["t"], [a, b], side="left")
    return {k: v[lo:hi] for k, v in ev.items()}


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("compress", [False, True])
def test_npz_round_trip(tmp_path, compress):
    ev = make_events(3000, T_HOUR, 20 * 60 * 1_000_000, seed=1)
    path = tmp_path / "rec.npz"
    eio.save_npz(path, ev, height=H, width=W, compress=compress)
    s = eio.load_npz(path)
    assert (s.height, s.width, s.capacity) == (H, W, len(ev["t"]))
    assert s.t0_us == T_HOUR
    np.testing.assert_array_equal(absolute_times(s), ev["t"])
    assert_same_events(s.to_numpy(), ev)
    # a stream saves back identically; capacity is honoured
    path2 = tmp_path / "rec2.npz"
    eio.save_npz(path2, s)
    s2 = eio.load_npz(path2, capacity=len(ev["t"]) + 7)
    assert s2.capacity == len(ev["t"]) + 7
    assert_same_events(s2.to_numpy(), ev)
    # uncompressed members are memory-mapped, compressed ones read whole
    src = eio._NpzSource(str(path))
    assert isinstance(src.cols["t"], np.memmap) != compress
    with np.load(path) as z:
        assert z["t"].dtype == np.int64 and int(z["height"]) == H and int(z["width"]) == W


def test_npz_time_slice(tmp_path):
    ev = make_events(5000, T_HOUR, 10 * 60 * 1_000_000, seed=2)
    path = tmp_path / "rec.npz"
    eio.save_npz(path, ev, H, W)
    rng = np.random.default_rng(3)
    for _ in range(10):
        a, b = np.sort(rng.integers(T_HOUR - 1000, int(ev["t"][-1]) + 1000, 2))
        b = b + 1
        s = eio.load_npz(path, t_start_us=int(a), t_end_us=int(b))
        assert s.t0_us == a
        assert_same_events(s.to_numpy(), ref_slice(ev, a, b))


@pytest.mark.parametrize("with_ms, compression", [(True, None), (False, None), (True, "gzip")])
def test_h5_round_trip_and_layout(tmp_path, with_ms, compression):
    ev = make_events(4000, T_HOUR, 30 * 60 * 1_000_000, seed=4)
    path = tmp_path / "rec.h5"
    eio.save_h5(path, ev, H, W, with_ms_to_idx=with_ms, compression=compression)
    s = eio.load_h5(path)
    assert (s.height, s.width) == (H, W) and s.t0_us == T_HOUR
    np.testing.assert_array_equal(absolute_times(s), ev["t"])
    assert_same_events(s.to_numpy(), ev)
    with h5py.File(path, "r") as f:
        t_off = int(f["t_offset"][()])
        rel = f["events/t"][:].astype(np.int64)
        np.testing.assert_array_equal(rel + t_off, ev["t"])
        assert set(np.unique(f["events/p"][:])) <= {0, 1}
        assert int(f.attrs["height"]) == H and int(f.attrs["width"]) == W
        assert ("ms_to_idx" in f) == with_ms
        if with_ms:
            ms = f["ms_to_idx"][:]
            assert ms[-1] == len(rel)
            for k in np.random.default_rng(5).integers(0, len(ms), 200):
                later = np.nonzero(rel >= 1000 * k)[0]
                assert ms[k] == (later[0] if len(later) else len(rel))
    # from a stream, with a size that must agree
    eio.save_h5(tmp_path / "s.h5", s)
    assert_same_events(eio.load_h5(tmp_path / "s.h5", height=H, width=W).to_numpy(), ev)
    with pytest.raises(ValueError, match="cannot save"):
        eio.save_h5(tmp_path / "bad.h5", s, height=H + 1)


def write_dsec(path, ev, t_offset):
    """A file as DSEC writes it: uint32 times relative to t_offset, no sensor size."""
    rel = ev["t"] - t_offset
    with h5py.File(path, "w") as f:
        f["events/x"] = ev["x"].astype(np.uint16)
        f["events/y"] = ev["y"].astype(np.uint16)
        f["events/t"] = rel.astype(np.uint32)
        f["events/p"] = (ev["p"] > 0).astype(np.uint8)
        f["t_offset"] = np.int64(t_offset)
        n_ms = int(rel[-1]) // 1000 + 1
        f["ms_to_idx"] = np.array([np.sum(rel < 1000 * k) for k in range(n_ms)], np.uint64)


def test_dsec_file(tmp_path):
    ev = make_events(3000, T_HOUR + 5_000, 40_000_000, seed=6)
    path = tmp_path / "events.h5"
    write_dsec(path, ev, t_offset=T_HOUR)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*sensor size"):
        eio.load_h5(path)
    s = eio.load_h5(path, height=H, width=W)
    assert_same_events(s.to_numpy(), ev)
    a, b = T_HOUR + 20_000_500, T_HOUR + 31_234_567
    s = eio.load_h5(path, height=H, width=W, t_start_us=a, t_end_us=b)
    assert_same_events(s.to_numpy(), ref_slice(ev, a, b))


def test_ms_to_idx_slicing_equals_binary_search(tmp_path):
    # 12k events over 3 s plus 5000 sharing one timestamp: buckets bigger than the search block
    ev = make_events(12_000, T_HOUR, 3_000_000, seed=7, dup_burst=5000)
    pa, pb = tmp_path / "ms.h5", tmp_path / "plain.h5"
    eio.save_h5(pa, ev, H, W, with_ms_to_idx=True)
    eio.save_h5(pb, ev, H, W, with_ms_to_idx=False)
    t = ev["t"]
    rng = np.random.default_rng(8)
    queries = np.concatenate([
        rng.integers(t[0] - 5000, t[-1] + 5000, 150),
        t[rng.integers(0, len(t), 50)],  # exact event times (incl. the burst)
        [t[0], t[0] - 1, t[-1], t[-1] + 1, t[-1] + 10_000, t[-1] + 10**9, t[len(t) // 3], t[len(t) // 3] + 1],
        t[-40:] - 1,  # the last millisecond buckets
        t[0] + 1000 * rng.integers(0, 3000, 30),  # ms boundaries
        [0],
    ])
    pc = tmp_path / "dsec.h5"  # shorter ms_to_idx (no entry past the last event's ms), uint32 times
    write_dsec(pc, ev, t_offset=int(t[0]) - 777)
    pd = tmp_path / "neg.h5"  # signed times, partly before t_offset (ms_to_idx covers t >= 0 only)
    t_off = int(t[100])
    with h5py.File(pd, "w") as f:
        for c in "xyp":
            f[f"events/{c}"] = ev[c]
        rel = t - t_off
        f["events/t"] = rel
        f["t_offset"] = np.int64(t_off)
        f["ms_to_idx"] = np.array([np.sum(rel < 1000 * k) for k in range(int(rel[-1]) // 1000 + 1)], np.int64)
    srcs = [eio._H5Source(str(p)) for p in (pa, pb, pc, pd)]
    assert [s.ms_to_idx is not None for s in srcs] == [True, False, True, True]
    try:
        for q in queries:
            ref = int(np.searchsorted(t, q, side="left"))
            assert [s.index(int(q)) for s in srcs] == [ref] * 4, q
    finally:
        for src in srcs:
            src.close()
    for _ in range(5):
        a, b = np.sort(rng.choice(queries, 2, replace=False))
        if b <= a:
            continue
        ra = eio.load_h5(pa, t_start_us=int(a), t_end_us=int(b)).to_numpy()
        rb = eio.load_h5(pb, t_start_us=int(a), t_end_us=int(b)).to_numpy()
        assert_same_events(ra, ref_slice(ev, a, b))
        assert_same_events(rb, ra)


@pytest.mark.parametrize("time_unit", ["s", "us"])
def test_txt_round_trip(tmp_path, time_unit):
    ev = make_events(2500, T_HOUR, 25 * 60 * 1_000_000, seed=9)
    path = tmp_path / "events.txt"
    eio.save_txt(path, ev, H, W, time_unit=time_unit)
    first = path.read_text().splitlines()[0].split()
    if time_unit == "s":
        assert first[0] == "3600.000123" and first[3] in "01"
    else:
        assert first[0] == str(T_HOUR)
    s = eio.load_txt(path, H, W, time_unit=time_unit)
    np.testing.assert_array_equal(absolute_times(s), ev["t"])
    assert_same_events(s.to_numpy(), ev)
    # tiny blocks: lines split across reads parse the same
    s_small = eio.load_txt(path, H, W, time_unit=time_unit, chunk_bytes=37)
    assert_same_events(s_small.to_numpy(), ev)
    a, b = int(ev["t"][500]), int(ev["t"][1700]) + 1
    part = eio.load_txt(path, H, W, time_unit=time_unit, t_start_us=a, t_end_us=b, chunk_bytes=1000)
    assert part.t0_us == a
    assert_same_events(part.to_numpy(), ref_slice(ev, a, b))


def test_txt_seconds_conversion(tmp_path):
    path = tmp_path / "events.txt"
    path.write_text(
        "# t x y p\n"
        "0.003811000 5 6 0\n"
        "0.003812\t7 8 1\n"
        "\n"
        "   \n"
        "1999.999999 1 2 1\r\n"
        "2000.000001000 3 4 0   # trailing comment\n"
        "2000.000001 3 4 1"  # no final newline
    )
    s = eio.load_txt(path, H, W)
    got = s.to_numpy()
    np.testing.assert_array_equal(got["t"], [3811, 3812, 1_999_999_999, 2_000_000_001, 2_000_000_001])
    np.testing.assert_array_equal(got["x"], [5, 7, 1, 3, 3])
    np.testing.assert_array_equal(got["p"], [-1, 1, 1, -1, 1])
    # hour-scale seconds with 9 decimals (ECD style) convert exactly to int64 µs
    rng = np.random.default_rng(10)
    t = np.sort(rng.integers(HOUR_US, HOUR_US + 2_000_000_000, 3000, dtype=np.int64))
    lines = [f"{v // 10**6}.{v % 10**6:06d}000 1 2 1\n" for v in t]
    path.write_text("".join(lines))
    np.testing.assert_array_equal(absolute_times(eio.load_txt(path, H, W)), t)
    np.testing.assert_array_equal(eio.seconds_to_us([float(l.split()[0]) for l in lines]), t)
    assert eio.seconds_to_us(np.array([0.003811, 3600.000001])).dtype == np.int64


def test_load_events_dispatch(tmp_path):
    ev = make_events(500, T_HOUR, 1_000_000, seed=11)
    eio.save_npz(tmp_path / "a.npz", ev, H, W)
    eio.save_h5(tmp_path / "a.hdf5", ev, H, W)
    eio.save_txt(tmp_path / "a.txt", ev, time_unit="us")
    for name, kw in [("a.npz", {}), ("a.hdf5", {}), ("a.txt", dict(height=H, width=W, time_unit="us"))]:
        assert_same_events(eio.load_events(tmp_path / name, **kw).to_numpy(), ev)
    with pytest.raises(ValueError, match=r"unsupported file type '\.evt'.*\.npz.*\.h5.*\.txt.*\.raw"):
        eio.load_events(tmp_path / "a.evt")


# ---------------------------------------------------------- windowed reading
WIN = 10_000_000  # 10 s


@pytest.fixture(scope="module")
def hour(tmp_path_factory):
    """20k events over an hour with a 2000-event burst; written in every format."""
    rng = np.random.default_rng(12)
    t0 = 1_234_567
    t = rng.integers(t0, t0 + HOUR_US, 18_000, dtype=np.int64)
    burst = rng.integers(t0 + 100 * WIN, t0 + 100 * WIN + 2_000_000, 2_000)
    edges = t0 + WIN * np.arange(1, 300, 7)  # events exactly on window boundaries
    t = np.sort(np.concatenate([t, burst, edges, [t0]]))
    n = len(t)
    ev = {
        "x": rng.integers(0, W, n),
        "y": rng.integers(0, H, n),
        "t": t,
        "p": rng.choice(np.array([-1, 1], np.int8), n),
    }
    d = tmp_path_factory.mktemp("hour")
    paths = {
        "h5_ms": d / "ms.h5",
        "h5": d / "plain.h5",
        "npz": d / "rec.npz",
        "npz_z": d / "rec_z.npz",
        "txt_s": d / "events_s.txt",
        "txt_us": d / "events_us.txt",
    }
    eio.save_h5(paths["h5_ms"], ev, H, W, compression="gzip")
    eio.save_h5(paths["h5"], ev, H, W, with_ms_to_idx=False)
    eio.save_npz(paths["npz"], ev, H, W)
    eio.save_npz(paths["npz_z"], ev, H, W, compress=True)
    eio.save_txt(paths["txt_s"], ev, time_unit="s")
    eio.save_txt(paths["txt_us"], ev, time_unit="us")
    return ev, paths


def window_kwargs(name):
    if name.startswith("txt"):
        return dict(height=H, width=W, time_unit=name[4:], chunk_bytes=50_000)
    return {}


def ref_windows(t, window, stride=None, start=None, end=None):
    stride = stride or window
    start = int(t[0]) if start is None else start
    end = int(t[-1]) + 1 if end is None else end
    a = np.arange(start, end, stride, dtype=np.int64)
    b = np.minimum(a + window, end)
    return a, b, np.searchsorted(t, b) - np.searchsorted(t, a)


@pytest.mark.parametrize("name", ["h5_ms", "h5", "npz", "npz_z", "txt_s", "txt_us"])
def test_iter_windows_hour(hour, name):
    ev, paths = hour
    a, _, counts = ref_windows(ev["t"], WIN)
    assert len(a) == 360 and counts.max() > 2000
    wins = list(eio.iter_windows(paths[name], WIN, **window_kwargs(name)))
    assert len(wins) == len(a)
    assert {w.capacity for w in wins} == {int(counts.max())}  # capacity=None: the fullest window
    np.testing.assert_array_equal([w.t0_us for w in wins], a)
    np.testing.assert_array_equal([int(w.num_valid()) for w in wins], counts)
    parts = [w.to_numpy() for w in wins]
    for w, p, start in zip(wins, parts, a):
        assert np.all((p["t"] >= start) & (p["t"] < start + WIN))
        assert int(np.asarray(w.t).max()) < WIN  # local int32 times stay small
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("x", "y", "t", "p")}
    assert_same_events(cat, ev)


@pytest.mark.parametrize("name", ["h5_ms", "npz", "txt_us"])
@pytest.mark.parametrize("window, stride", [(10_000_000, 7_000_000), (3_000_000, 25_000_000)])
def test_iter_windows_stride_start_end(hour, name, window, stride):
    ev, paths = hour
    start, end = 1_234_567 + 987_654_321, 1_234_567 + 1_600_000_000
    a, b, counts = ref_windows(ev["t"], window, stride, start, end)
    wins = list(
        eio.iter_windows(paths[name], window, capacity=2500, start_us=start, end_us=end, stride_us=stride,
                         **window_kwargs(name))
    )
    assert len(wins) == len(a) and all(w.capacity == 2500 for w in wins)
    for w, ak, bk in zip(wins, a, b):
        assert w.t0_us == ak
        assert_same_events(w.to_numpy(), ref_slice(ev, ak, bk))


def test_h5_windows_read_only_slices(hour, monkeypatch):
    ev, paths = hour
    n = len(ev["t"])
    _, _, counts = ref_windows(ev["t"], WIN)
    log = []
    orig = h5py.Dataset.__getitem__

    def spy(self, *args, **kwargs):
        out = orig(self, *args, **kwargs)
        log.append((self.name, int(np.size(out))))
        return out

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    for name in ("h5_ms", "h5"):
        log.clear()
        wins = eio.iter_windows(paths[name], WIN, capacity=int(counts.max()))
        total = sum(int(w.num_valid()) for w in wins)
        assert total == n
        t_reads = [size for ds, size in log if ds == "/events/t"]
        x_reads = [size for ds, size in log if ds == "/events/x"]
        assert sum(x_reads) == n  # every event read once, window by window
        assert max(x_reads) == counts.max() < n
        assert max(t_reads) <= max(eio._SEARCH_BLOCK, counts.max()) < n  # never the whole column
        if name == "h5_ms":
            assert sum(t_reads) <= n + 10 * len(counts)
            assert max(size for ds, size in log if ds == "/ms_to_idx") == 1


def test_window_overflow(hour):
    ev, paths = hour
    _, _, counts = ref_windows(ev["t"], WIN)
    cap = int(counts.max()) - 1
    k = int(np.argmax(counts))
    for name in ("h5_ms", "txt_us"):
        path = paths[name]
        with pytest.raises(ValueError, match=re.escape(str(path)) + f": window {k} .* holds {counts.max()} events"):
            list(eio.iter_windows(path, WIN, capacity=cap, **window_kwargs(name)))
        with pytest.warns(RuntimeWarning, match=f"window {k} .*dropped the 1 oldest"):
            wins = list(eio.iter_windows(path, WIN, capacity=cap, on_overflow="truncate", **window_kwargs(name)))
        a = wins[k].t0_us
        full = ref_slice(ev, a, a + WIN)
        assert_same_events(wins[k].to_numpy(), {key: v[1:] for key, v in full.items()})


def test_iter_windows_empty_windows_and_args(tmp_path):
    ev = make_events(50, 5_000_000, 1_000_000, seed=13)
    path = tmp_path / "r.h5"
    eio.save_h5(path, ev, H, W)
    wins = list(eio.iter_windows(path, 1_000_000, start_us=0, end_us=8_000_000, capacity=64))
    assert [w.t0_us for w in wins] == list(range(0, 8_000_000, 1_000_000))
    assert [int(w.num_valid()) for w in wins] == [0] * 5 + [50, 0, 0]
    with pytest.raises(ValueError, match="window_us"):
        eio.iter_windows(path, 0)
    with pytest.raises(ValueError, match="window_us"):
        eio.iter_windows(path, 2**31)
    with pytest.raises(ValueError, match="on_overflow"):
        eio.iter_windows(path, 1000, on_overflow="drop")
    with pytest.raises(ValueError, match="end_us"):
        eio.iter_windows(path, 1000, start_us=10, end_us=10)
    with pytest.raises(ValueError, match="fmt"):
        eio.iter_windows(path, 1000, fmt="mp4")
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "e.txt")) + ".*sensor size"):
        eio.iter_windows(tmp_path / "e.txt", 1000)


def test_long_recording_needs_windows(tmp_path):
    ev = make_events(100, T_HOUR, HOUR_US, seed=14)
    path = tmp_path / "long.npz"
    eio.save_npz(path, ev, H, W)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*iter_windows"):
        eio.load_npz(path)
    # a slice of it loads fine, still exact in absolute time
    a = T_HOUR + 1_800_000_000
    s = eio.load_npz(path, t_start_us=a, t_end_us=a + 600_000_000)
    np.testing.assert_array_equal(absolute_times(s), ref_slice(ev, a, a + 600_000_000)["t"])


# ------------------------------------------------------------ malformed files
def _good():
    return make_events(40, 1000, 100_000, seed=15)


def _npz(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _h5(path, drop=None, **override):
    ev = _good()
    cols = {f"events/{k}": v for k, v in ev.items()}
    cols.update(override)
    with h5py.File(path, "w") as f:
        for k, v in cols.items():
            if k != drop:
                f[k] = v
        f.attrs["height"], f.attrs["width"] = H, W


def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _corrupt_middle(path):
    data = bytearray(path.read_bytes())
    m = len(data) // 3
    data[m : m + 64] = b"\x00" * 64
    path.write_bytes(bytes(data))


def _bad_npz(case, path):
    ev = _good()
    size = dict(height=np.int64(H), width=np.int64(W))
    if case == "missing":
        _npz(path, x=ev["x"], y=ev["y"], t=ev["t"], **size)
    elif case == "dtype":
        _npz(path, **{**ev, "t": ev["t"].astype(np.float64)}, **size)
    elif case == "lengths":
        _npz(path, **{**ev, "y": ev["y"][:-3]}, **size)
    elif case == "2d":
        _npz(path, **{**ev, "x": ev["x"].reshape(4, 10)}, **size)
    elif case == "truncated":
        eio.save_npz(path, ev, H, W)
        _truncate(path)
    elif case == "corrupt_compressed":
        big = make_events(5000, 1000, 10_000_000, seed=16)
        eio.save_npz(path, big, H, W, compress=True)
        _corrupt_middle(path)
    elif case == "not_zip":
        path.write_bytes(b"this is not a zip archive at all" * 10)
    elif case == "pickled":
        _npz(path, **{**ev, "p": np.array([object()] * 40)}, **size)
    elif case == "no_size":
        _npz(path, **ev)
    elif case == "x_range":
        _npz(path, **{**ev, "x": np.where(np.arange(40) == 17, W, ev["x"])}, **size)
    elif case == "unsorted":
        _npz(path, **{**ev, "t": ev["t"][::-1].copy()}, **size)
    elif case == "polarity":
        _npz(path, **{**ev, "p": np.full(40, 3, np.int8)}, **size)


NPZ_CASES = {
    "missing": "missing array 'p'",
    "dtype": "array 't' has dtype float64",
    "lengths": "lengths differ",
    "2d": "array 'x' must be 1-D",
    "truncated": "corrupted or truncated",
    "corrupt_compressed": "corrupted or truncated",
    "not_zip": "not a readable .npz",
    "pickled": "array 'p'",
    "no_size": "sensor size",
    "x_range": r"x\[17\]=32 is outside the sensor",
    "unsorted": "timestamps decrease",
    "polarity": "not a valid polarity",
}


@pytest.mark.parametrize("case", sorted(NPZ_CASES))
def test_malformed_npz(tmp_path, case):
    path = tmp_path / f"bad_{case}.npz"
    _bad_npz(case, path)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + NPZ_CASES[case]):
        eio.load_npz(path)


def _bad_h5(case, path):
    ev = _good()
    if case == "missing":
        _h5(path, drop="events/p")
    elif case == "dtype":
        _h5(path, **{"events/t": ev["t"].astype(np.float64)})
    elif case == "lengths":
        _h5(path, **{"events/x": ev["x"][:10]})
    elif case == "group":
        with h5py.File(path, "w") as f:
            for k in "xyt":
                f[f"events/{k}"] = ev[k]
            f.create_group("events/p")
    elif case == "truncated":
        eio.save_h5(path, make_events(5000, 1000, 10_000_000, seed=17), H, W)
        _truncate(path)
    elif case == "not_h5":
        path.write_bytes(b"\x89HDF garbage" * 50)
    elif case == "no_size":
        write_dsec(path, ev, 0)
    elif case == "t_offset":
        _h5(path, t_offset=np.float64(2.5))
    elif case == "ms_to_idx":
        _h5(path, ms_to_idx=np.arange(101, dtype=np.uint64))
    elif case == "ms_to_idx_low":
        _h5(path, ms_to_idx=np.zeros(101, dtype=np.uint64))
    elif case == "ms_dtype":
        _h5(path, ms_to_idx=np.zeros(5, np.float32))
    elif case == "x_range":
        _h5(path, **{"events/x": np.where(np.arange(40) == 39, -1, ev["x"])})


H5_CASES = {
    "missing": "missing dataset 'events/p'",
    "dtype": "dataset 'events/t' has dtype float64",
    "lengths": "lengths differ: dataset 'events/x' has 10 events",
    "group": "'events/p' is a Group",
    "truncated": "not a readable HDF5 file",
    "not_h5": "not a readable HDF5 file",
    "no_size": "sensor size",
    "t_offset": "t_offset",
    "ms_to_idx": "ms_to_idx.* does not match events/t",
    "ms_to_idx_low": "ms_to_idx.* does not match events/t",
    "ms_dtype": "'ms_to_idx' has dtype float32",
    "x_range": r"x\[39\]=-1 is outside the sensor",
}


@pytest.mark.parametrize("case", sorted(H5_CASES))
def test_malformed_h5(tmp_path, case):
    path = tmp_path / f"bad_{case}.h5"
    _bad_h5(case, path)
    kw = {"t_start_us": 30_000} if case.startswith("ms_to_idx") else {}
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + H5_CASES[case]):
        eio.load_h5(path, **kw)


def test_value_error_names_window(tmp_path):
    ev = make_events(400, 1000, 4_000_000, seed=18)
    ev["y"][300] = H + 5
    k = int((ev["t"][300] - ev["t"][0]) // 1_000_000)
    for path, kw in [(tmp_path / "w.npz", {}), (tmp_path / "w.h5", {})]:
        arrays = {**ev, "height": np.int64(H), "width": np.int64(W)}
        if path.suffix == ".npz":
            _npz(path, **arrays)
        else:
            with h5py.File(path, "w") as f:
                for c in "xytp":
                    f[f"events/{c}"] = ev[c]
                f.attrs["height"], f.attrs["width"] = H, W
        with pytest.raises(ValueError, match=re.escape(str(path)) + f": window {k} .*y\\[\\d+\\]={H + 5}"):
            list(eio.iter_windows(path, 1_000_000, **kw))


TXT_CASES = {
    "columns": ("10 1 2 1\n20 1 2 0\n30 1 2\n", "line 3: expected 4 numeric columns"),
    "text": ("# header\n10 1 2 1\nabc 1 2 1\n", "line 3: expected 4 numeric columns"),
    "five": ("10 1 2 1 7\n", "line 1: expected 4 numeric columns"),
    "us_float": ("10 1 2 1\n10.5 1 2 1\n", r"line 2: .*time_unit='us' expects integer"),
    "decreasing": ("10 1 2 1\n20 1 2 1\n\n15 1 2 1\n", "line 4: timestamp 15 µs is earlier"),
    "x_range": ("10 1 2 1\n11 32 2 1\n", r"line 2: x=32 is outside the sensor"),
    "y_range": ("10 1 24 1\n", r"line 1: y=24 is outside the sensor"),
    "polarity": ("10 1 2 1\n11 1 2 2\n", "line 2: polarity 2"),
    "mixed": ("10 1 2 1\n11 1 2 -1\n12 1 2 0\n", "line 3: polarity 0 mixes conventions"),
    "mixed2": ("10 1 2 0\n11 1 2 1\n12 1 2 -1\n", "line 3: polarity -1 mixes conventions"),
    "negative": ("-5 1 2 1\n", "line 1: timestamp -5 µs is negative"),
    "binary": (None, "line 2: not UTF-8"),
}


@pytest.mark.parametrize("case", sorted(TXT_CASES))
def test_malformed_txt(tmp_path, case):
    content, msg = TXT_CASES[case]
    path = tmp_path / f"bad_{case}.txt"
    if content is None:
        path.write_bytes(b"10 1 2 1\n" + bytes(range(128, 256)) + b"\n")
    else:
        path.write_text(content)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": " + msg):
        eio.load_txt(path, H, W, time_unit="us")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": " + msg):
        list(eio.iter_windows(path, 5, height=H, width=W, time_unit="us", chunk_bytes=9, capacity=8))


def test_txt_line_numbers_across_blocks(tmp_path):
    t = np.arange(1000, 1000 + 10 * 500, 10)
    lines = [f"{v} 1 2 1" for v in t]
    lines[401] = "# a comment"
    lines[437] = f"{t[437]} 1 2"
    path = tmp_path / "long.txt"
    path.write_text("\n".join(lines) + "\n")
    for chunk in (64, 1000, 1 << 20):
        with pytest.raises(ValueError, match=re.escape(str(path)) + ": line 438: expected 4 numeric"):
            eio.load_txt(path, H, W, time_unit="us", chunk_bytes=chunk)
    lines[437] = f"{t[437]} 1 2 1"
    lines[300] = f"{t[299] - 1} 1 2 1"  # earlier than line 300
    path.write_text("\n".join(lines) + "\n")
    for chunk in (64, 1 << 20):
        with pytest.raises(ValueError, match="line 301: timestamp .* earlier"):
            eio.load_txt(path, H, W, time_unit="us", chunk_bytes=chunk)


def test_txt_seconds_malformed(tmp_path):
    path = tmp_path / "s.txt"
    path.write_text("0.1 1 2 1\n0.2 1.5 2 1\n")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": line 2: x, y, p must be integers"):
        eio.load_txt(path, H, W)
    path.write_text("0.1 1 2 1\nnan 1 2 1\n")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": line 2: value is not finite"):
        eio.load_txt(path, H, W)
    with pytest.raises(ValueError, match="time_unit"):
        eio.load_txt(path, H, W, time_unit="ms")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*sensor size"):
        eio.load_txt(path)


def test_empty_text_file(tmp_path):
    path = tmp_path / "e.txt"
    path.write_text("# nothing here\n\n")
    s = eio.load_txt(path, H, W)
    assert s.capacity == 1 and int(s.num_valid()) == 0
    assert list(eio.iter_windows(path, 1000, height=H, width=W)) == []


@pytest.mark.parametrize("loader, suffix", [(eio.load_npz, "npz"), (eio.load_h5, "h5"), (eio.load_txt, "txt")])
def test_missing_file(tmp_path, loader, suffix):
    path = tmp_path / f"nope.{suffix}"
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        loader(path, height=H, width=W)
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        eio.iter_windows(path, 1000, height=H, width=W)


def test_save_validation(tmp_path):
    ev = _good()
    path = tmp_path / "o.npz"
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": height and width are required"):
        eio.save_npz(path, ev)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*lack \\['p'\\]"):
        eio.save_npz(path, {k: ev[k] for k in "xyt"}, H, W)
    with pytest.raises(ValueError, match="timestamps decrease"):
        eio.save_h5(tmp_path / "o.h5", {**ev, "t": ev["t"][::-1]}, H, W)
    with pytest.raises(ValueError, match=r"x\[0\]=99 is outside"):
        eio.save_txt(tmp_path / "o.txt", {**ev, "x": np.full(40, 99)}, H, W)
    with pytest.raises(ValueError, match="cannot save"):
        eio.save_npz(path, [1, 2, 3], H, W)
    # a dict carrying its own size (as np.load gives it back) is accepted
    eio.save_npz(path, {**ev, "height": H, "width": W})
    with np.load(path) as z:
        eio.save_npz(tmp_path / "copy.npz", dict(z))
    assert_same_events(eio.load_npz(tmp_path / "copy.npz").to_numpy(), ev)


@pytest.mark.parametrize("suffix", ["npz", "h5", "txt"])
def test_empty_recording_round_trip(tmp_path, suffix):
    path = tmp_path / f"empty.{suffix}"
    getattr(eio, f"save_{suffix}")(path, {k: np.zeros(0, np.int64) for k in "xytp"}, H, W)
    s = eio.load_events(path, height=H, width=W)
    assert (s.capacity, int(s.num_valid()), s.height, s.width) == (1, 0, H, W)
    assert list(eio.iter_windows(path, 100, height=H, width=W)) == []
    wins = list(eio.iter_windows(path, 100, height=H, width=W, start_us=0, end_us=250))
    assert [w.t0_us for w in wins] == [0, 100, 200] and all(int(w.num_valid()) == 0 for w in wins)


def test_h5py_missing_gives_install_hint(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(ImportError, match=re.escape("pip install 'eventvla-jax[io]'")):
        eio.load_h5(tmp_path / "x.h5", height=H, width=W)
    with pytest.raises(ImportError, match=re.escape("pip install 'eventvla-jax[io]'")):
        eio.save_h5(tmp_path / "x.h5", _good(), H, W)


# ------------------------------------------------------------- units, sparse files, unsorted files
def test_integer_microseconds_read_as_seconds_are_refused_naming_time_unit(tmp_path):
    path = tmp_path / "us.txt"
    path.write_text("# t x y p\n1000000 1 2 1\n1000500 3 4 0\n1002000 5 6 1\n")
    msg = r"whole numbers .*as seconds .*span 2000 s.*as microseconds .*0.002 s.*time_unit='us'"
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": lines 2..4: .*" + msg):
        eio.load_txt(path, H, W)
    with pytest.raises(ValueError, match=msg):
        list(eio.iter_windows(path, 1000, height=H, width=W))  # capacity=None: the sizing pass refuses too
    assert eio.load_txt(path, H, W, time_unit="us").to_numpy()["t"].tolist() == [1000000, 1000500, 1002000]
    path.write_text("0 1 2 1\n0 3 4 0\n")  # all at 0: the same in either unit
    assert int(eio.load_txt(path, H, W).num_valid()) == 2


@pytest.mark.parametrize("suffix", ["npz", "txt"])
def test_sizing_windows_of_a_sparse_recording_never_walks_its_empty_windows(tmp_path, suffix):
    import itertools
    import signal

    far = 10**12  # 11.6 days after the first events: 1e9 windows of 1 ms between them
    ev = {"x": np.array([1, 2, 3]), "y": np.array([1, 2, 3]), "t": np.array([0, 5, far]), "p": np.array([1, -1, 1])}
    path = tmp_path / f"sparse.{suffix}"
    (eio.save_npz if suffix == "npz" else eio.save_txt)(path, ev, height=H, width=W, **(
        {"time_unit": "us"} if suffix == "txt" else {}))
    kw = dict(height=H, width=W) if suffix == "npz" else dict(height=H, width=W, time_unit="us")

    def too_slow(*_):
        raise TimeoutError("iter_windows walks every empty window to size its capacity")

    old = signal.signal(signal.SIGALRM, too_slow)
    signal.alarm(20)
    try:
        wins = list(itertools.islice(eio.iter_windows(path, 1000, **kw), 2))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert wins[0].capacity == 2 and int(wins[0].num_valid()) == 2 and int(wins[1].num_valid()) == 0


@pytest.mark.parametrize("suffix", ["npz", "h5"])
def test_unsorted_files_are_refused_when_read_by_time_window(tmp_path, suffix):
    rng = np.random.default_rng(21)
    n = 5000
    t = np.arange(n, dtype=np.int64)[::-1] * 10 + 1_000_000  # newest first: a window finds no events
    cols = {"x": rng.integers(0, W, n), "y": rng.integers(0, H, n), "t": t, "p": rng.choice([0, 1], n)}
    path = tmp_path / f"shuffled.{suffix}"
    if suffix == "npz":
        np.savez(path, **cols, height=np.int64(H), width=np.int64(W))
        load = eio.load_npz
    else:
        with h5py.File(path, "w") as f:
            for k, v in cols.items():
                f.create_dataset(f"events/{k}", data=v)
            f.attrs["height"], f.attrs["width"] = H, W
        load = eio.load_h5
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": .*not sorted by time"):
        load(path, t_start_us=1_010_000, t_end_us=1_020_000)
    with pytest.raises(ValueError, match="not sorted by time"):
        list(eio.iter_windows(path, 5_000, capacity=4096))
