"""Native event-camera formats: our loaders against the decoders' own output on genuine recordings.

The samples (tests/data/samples/README.md says where each comes from) are read once with the
library's own API (expelliarmus ``Wizard.read``, aedat ``Decoder``) or, for N-MNIST, with a slow
byte-by-byte reference, and must give the same events through ``load_events`` / ``iter_windows``.
"""
from __future__ import annotations

import importlib.util
import os
import struct
import sys

import numpy as np
import pytest

from eventvla_jax.events import formats as fmts
from eventvla_jax.events import io as eio

SAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, "data", "samples")


def sample(name):
    return os.path.join(SAMPLES, name)


# name, decoder module, format, (height, width) to pass (None: the file stores it), stored size,
# facts of the recording (count, first t, last t), independent of any decoder
CASES = {
    "evt2_gen3.raw": ("expelliarmus", "evt2", (480, 640), (None, None), (38712, 1317888, 1321388)),
    "evt3_gen41.raw": ("expelliarmus", "evt3", (720, 1280), (None, None), (46159, 11718656, 11728657)),
    "ncars.dat": ("expelliarmus", "dat", (240, 304), (None, None), (2009, 0, 99952)),
    "dvxplorer.aedat4": ("aedat", "aedat4", None, (240, 320), (20775, 1605537493718345, 1605537493858333)),
    "nmnist.bin": (None, "nmnist", (34, 34), (None, None), (4325, 654, 311175)),
}


def nmnist_reference(path):
    """Byte-by-byte N-MNIST decode (40-bit big-endian events, y == 240 marks a 2**13 µs overflow)."""
    data = open(path, "rb").read()
    out = {"x": [], "y": [], "t": [], "p": []}
    offset = 0
    for i in range(0, len(data), 5):
        b0, b1, b2, b3, b4 = data[i : i + 5]
        word = (b0 << 32) | (b1 << 24) | (b2 << 16) | (b3 << 8) | b4
        y = (word >> 24) & 0xFF
        if y == 240:
            offset += 2**13
            continue
        out["x"].append(word >> 32)
        out["y"].append(y)
        out["p"].append((word >> 23) & 1)
        out["t"].append((word & (2**23 - 1)) + offset)
    return {k: np.asarray(v, np.int64) for k, v in out.items()}


def library_decode(name):
    """The decoder's own output as {x, y, t, p in {0, 1}} int64 arrays."""
    module, fmt, *_ = CASES[name]
    path = sample(name)
    if module is None:
        return nmnist_reference(path)
    lib = pytest.importorskip(module)
    if module == "expelliarmus":
        arr = lib.Wizard(encoding=fmt).read(path)
    else:
        dec = lib.Decoder(path)
        sid = min(k for k, v in dec.id_to_stream().items() if v["type"] == "events")
        arr = np.concatenate([pk["events"] for pk in dec if pk["stream_id"] == sid and "events" in pk])
    return {k: np.asarray(arr[k]).astype(np.int64) for k in ("x", "y", "t", "p")}


def size_kw(name):
    size = CASES[name][2]
    return {} if size is None else {"height": size[0], "width": size[1]}


def as_library(ev):
    return {"x": ev["x"], "y": ev["y"], "t": ev["t"], "p": (ev["p"] > 0).astype(np.int64)}


def assert_same(ours, ref):
    for k in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(np.asarray(ours[k], np.int64), ref[k], err_msg=k)


@pytest.mark.parametrize("name", sorted(CASES))
def test_load_events_equals_the_decoders_output(name):
    module, fmt, _, stored, (count, t_first, t_last) = CASES[name]
    ref = library_decode(name)
    assert (len(ref["t"]), ref["t"][0], ref["t"][-1]) == (count, t_first, t_last)
    info = fmts.file_info(sample(name))
    assert info.format == fmt and (info.height, info.width) == stored
    s = eio.load_events(sample(name), **size_kw(name))
    assert int(s.num_valid()) == count and s.t0_us == t_first
    if stored[0] is not None:
        assert (s.height, s.width) == stored
    assert_same(as_library(s.to_numpy()), ref)


@pytest.mark.parametrize("name", sorted(CASES))
def test_iter_windows_cover_the_recording_exactly(name):
    ref = library_decode(name)
    t = ref["t"]
    window = int(t[-1] - t[0]) // 5 + 1
    ws = list(eio.iter_windows(sample(name), window, chunk_events=3000, **size_kw(name)))
    assert len(ws) == 5
    for k, w in enumerate(ws):
        a = int(t[0]) + k * window
        assert w.t0_us == a
        ev = w.to_numpy()
        assert ((ev["t"] >= a) & (ev["t"] < a + window)).all()
        assert int(w.num_valid()) == int(((t >= a) & (t < a + window)).sum())
    got = {k: np.concatenate([w.to_numpy()[k] for w in ws]) for k in ("x", "y", "t", "p")}
    assert_same(as_library(got), ref)


@pytest.mark.parametrize("name", sorted(CASES))
def test_time_slice(name):
    ref = library_decode(name)
    t = ref["t"]
    a, b = int(t[len(t) // 3]), int(t[2 * len(t) // 3])
    s = eio.load_events(sample(name), t_start_us=a, t_end_us=b, **size_kw(name))
    keep = (t >= a) & (t < b)
    assert s.t0_us == a
    assert_same(as_library(s.to_numpy()), {k: v[keep] for k, v in ref.items()})


def test_windows_decode_lazily_never_the_whole_file(monkeypatch):
    """A window reader decodes block by block: after the first window only the blocks it needed."""
    expelliarmus = pytest.importorskip("expelliarmus")
    aedat = pytest.importorskip("aedat")

    def whole(*a, **k):
        raise AssertionError("the whole file was decoded")

    monkeypatch.setattr(expelliarmus.Wizard, "read", whole)
    pulled = []
    real = fmts._prophesee_blocks

    def counting(path, fmt, chunk_events):
        for blk in real(path, fmt, chunk_events):
            pulled.append(len(blk["t"]))
            yield blk

    monkeypatch.setattr(fmts, "_prophesee_blocks", counting)
    it = eio.iter_windows(sample("evt2_gen3.raw"), 200, capacity=20000, height=480, width=640, chunk_events=1000)
    first = next(it)
    assert int(first.num_valid()) > 0
    assert len(pulled) <= int(first.num_valid()) // 1000 + 2 and sum(pulled) < 38712 // 4

    packets = []
    real_decoder = aedat.Decoder

    class Counting:
        def __init__(self, path):
            self.d = real_decoder(path)

        def id_to_stream(self):
            return self.d.id_to_stream()

        def __iter__(self):
            return self

        def __next__(self):
            packets.append(1)
            return next(self.d)

    monkeypatch.setattr(aedat, "Decoder", Counting)
    it = eio.iter_windows(sample("dvxplorer.aedat4"), 2000, capacity=20000)
    next(it)
    assert 0 < len(packets) <= 6  # two packets (events, IMU) every ~7 ms


def _evt3_body():
    raw = open(sample("evt3_gen41.raw"), "rb").read()
    marker = b"% system_ID 48\n"
    return raw[raw.index(marker) + len(marker) :]


def test_header_geometry_and_encoding_come_from_the_file(tmp_path):
    pytest.importorskip("expelliarmus")
    body = _evt3_body()
    newer = tmp_path / "rec.raw"
    newer.write_bytes(b"% camera_integrator_name Prophesee\n% format EVT3;height=720;width=1280\n% end\n" + body)
    info = fmts.file_info(newer)
    assert (info.format, info.height, info.width) == ("evt3", 720, 1280)
    s = eio.load_events(newer)
    assert (s.height, s.width) == (720, 1280)
    ref = library_decode("evt3_gen41.raw")
    assert_same(as_library(s.to_numpy()), ref)
    with pytest.raises(ValueError, match="height=480 was passed but the file stores height=720"):
        eio.load_events(newer, height=480, width=1280)
    geom = tmp_path / "geom.raw"
    geom.write_bytes(b"% evt 3.0\n% geometry 1280x720\n" + body)
    assert (fmts.file_info(geom).height, fmts.file_info(geom).width) == (720, 1280)
    with pytest.raises(ValueError, match="fmt='evt2' was passed but the header says 'evt3'"):
        list(eio.iter_windows(geom, 1000, fmt="evt2"))
    evt21 = tmp_path / "evt21.raw"
    evt21.write_bytes(b"% format EVT21;height=720;width=1280\n% end\n" + body)
    with pytest.raises(ValueError, match="'EVT21' is not supported"):
        eio.load_events(evt21)
    bare = tmp_path / "bare.raw"
    bare.write_bytes(body)
    with pytest.raises(ValueError, match="not a Prophesee RAW file"):
        eio.load_events(bare, height=720, width=1280)


def test_missing_sensor_size_and_events_outside_it(tmp_path):
    with pytest.raises(ValueError, match=r"pass height= and width= \(N-MNIST: height=34, width=34\)"):
        eio.load_events(sample("nmnist.bin"))
    with pytest.raises(ValueError, match=r"event 0: x=7 is outside the sensor \(0 <= x < 5\)"):
        eio.load_events(sample("nmnist.bin"), height=34, width=5)
    pytest.importorskip("expelliarmus")
    with pytest.raises(ValueError, match="Gen3 VGA: height=480, width=640"):
        eio.load_events(sample("evt2_gen3.raw"))


def test_missing_decoder_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "expelliarmus", None)
    monkeypatch.setitem(sys.modules, "aedat", None)
    with pytest.raises(ImportError, match=r"needs expelliarmus: pip install 'eventvla-jax\[io\]'"):
        eio.load_events(sample("evt3_gen41.raw"), height=720, width=1280)
    with pytest.raises(ImportError, match=r"needs aedat: pip install 'eventvla-jax\[io\]'"):
        list(eio.iter_windows(sample("dvxplorer.aedat4"), 1000))


def _write_nmnist(path, events):
    """events: (x, y, p, t) tuples -> 5-byte records."""
    with open(path, "wb") as f:
        for x, y, p, t in events:
            f.write(struct.pack(">Q", (x << 32) | (y << 24) | (p << 23) | t)[3:])


def test_nmnist_overflow_markers_and_malformed_files(tmp_path):
    path = tmp_path / "ovf.bin"
    # an overflow marker (y == 240) between events at the end of the 23-bit range
    _write_nmnist(path, [(1, 2, 1, 8000), (3, 4, 0, 8190), (0, 240, 0, 0), (5, 6, 1, 5), (7, 8, 0, 9)])
    s = eio.load_nmnist(path, height=34, width=34)
    ev = s.to_numpy()
    np.testing.assert_array_equal(ev["t"], [8000, 8190, 8192 + 5, 8192 + 9])
    np.testing.assert_array_equal(ev["x"], [1, 3, 5, 7])
    np.testing.assert_array_equal(ev["p"], [1, -1, 1, -1])
    assert_same(as_library(ev), nmnist_reference(path))
    if importlib.util.find_spec("tonic") is not None:  # the bench extra: Tonic's reader agrees
        import tonic.io

        dtype = np.dtype([("x", int), ("y", int), ("t", int), ("p", int)])
        arr = tonic.io.read_mnist_file(str(path), dtype=dtype)
        assert_same(as_library(ev), {k: arr[k] for k in ("x", "y", "t", "p")})
    cut = tmp_path / "cut.bin"
    cut.write_bytes(open(sample("nmnist.bin"), "rb").read()[:-2])
    with pytest.raises(ValueError, match="not a whole number of 5-byte N-MNIST events"):
        eio.load_events(cut, height=34, width=34)
    back = tmp_path / "back.bin"
    _write_nmnist(back, [(1, 1, 1, 100), (2, 2, 1, 50)])
    with pytest.raises(ValueError, match="event 1: timestamp 50 µs is earlier than the previous event's 100 µs"):
        eio.load_events(back, height=34, width=34)


def test_aedat_versions_are_checked(tmp_path):
    old = tmp_path / "old.aedat"
    old.write_bytes(b"#!AER-DAT3.1\r\n#Format: RAW\r\n" + bytes(64))
    with pytest.raises(ValueError, match="AEDAT 3.1 is not supported, only AEDAT 4.0"):
        eio.load_events(old)
    junk = tmp_path / "junk.aedat4"
    junk.write_bytes(bytes(64))
    with pytest.raises(ValueError, match="not an AEDAT 4 file"):
        eio.load_events(junk)
    pytest.importorskip("aedat")
    good = open(sample("dvxplorer.aedat4"), "rb").read()
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(good[: len(good) - 100])
    with pytest.raises(ValueError, match="cannot be decoded"):
        eio.load_events(cut)


def test_unsupported_suffix_lists_the_formats(tmp_path):
    p = tmp_path / "rec.evt"
    p.write_bytes(b"")
    with pytest.raises(ValueError, match=r"unsupported file type '\.evt'; supported: .*\.raw, \.dat, \.aedat4"):
        eio.load_events(p)


# ------------------------------------------------------------------ DSEC HDF5 with its filters
def _dsec_file(path, hdf5plugin, h5py, n=5000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 300_000, n)).astype(np.int64)
    ev = {"x": rng.integers(0, 640, n).astype(np.uint16), "y": rng.integers(0, 480, n).astype(np.uint16),
          "t": t, "p": rng.integers(0, 2, n).astype(np.uint8)}
    comp = hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE)
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        for k, v in ev.items():
            g.create_dataset(k, data=v, chunks=(1024,), **comp)
        f.create_dataset("t_offset", data=np.int64(7_000_000))
        f.create_dataset("ms_to_idx", data=np.searchsorted(t, np.arange(0, 301) * 1000).astype(np.uint64), **comp)
    return ev


def test_dsec_blosc_zstd_file_reads_through_hdf5plugin(tmp_path, monkeypatch):
    hdf5plugin = pytest.importorskip("hdf5plugin")
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "events.h5"
    ev = _dsec_file(path, hdf5plugin, h5py)
    with h5py.File(path, "r") as f:  # h5py's own decode
        ref = {k: f[f"events/{k}"][:].astype(np.int64) for k in ("x", "y", "t", "p")}
    assert_same(ref, {k: v.astype(np.int64) for k, v in ev.items()})
    ref["t"] = ref["t"] + 7_000_000
    s = eio.load_events(path, height=480, width=640)
    assert_same(as_library(s.to_numpy()), ref)
    a, b = 7_100_000, 7_200_000
    s = eio.load_h5(path, height=480, width=640, t_start_us=a, t_end_us=b)
    keep = (ref["t"] >= a) & (ref["t"] < b)
    assert_same(as_library(s.to_numpy()), {k: v[keep] for k, v in ref.items()})

    real = h5py.h5z.filter_avail
    monkeypatch.setattr(h5py.h5z, "filter_avail", lambda code: False if code == 32001 else real(code))
    with pytest.raises(ValueError, match=r"filter 32001 \(blosc\), which is not installed: pip install 'eventvla-jax\[io\]'"):
        eio.load_events(path, height=480, width=640)
