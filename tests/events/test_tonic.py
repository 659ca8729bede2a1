"""Agreement with Tonic (the `bench` extra) on genuine recordings, under matched settings.

Where the definitions differ (docs/event_files.md, "Tonic"), the tests state the difference exactly:

* windows: ours ``(t_end - W, t_end]``, Tonic's ``[a, a + W)``: with integer µs, Tonic's frame i
  (``a = t_first + i W``) is our window ending at ``t_end = a + W - 1``;
* time surface: Tonic's surface i is taken at ``T = t_first + (i + 1) dt`` over events ``t < T``,
  ours over ``t <= t_end``: equal at ``t_end = T`` when no event lies exactly at ``T``;
* voxel grid: Tonic's ``ToVoxelGrid(n_time_bins=N)`` normalises time by the first and last event
  to ``[0, N]`` and drops what falls on ``N``; ours maps the window ``(t_end - W, t_end]`` to
  ``[0, bins - 1]``.  With ``bins = N + 1``, ``t_end`` = the last event and ``W`` = the
  recording's span, our first N bins equal Tonic's grid except the first event, which lies on our
  window's open end (Tonic puts its polarity in bin 0).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from eventvla_jax.events import (
    CountConfig,
    EventStream,
    TimeSurfaceConfig,
    VoxelGridConfig,
    event_count,
    load_events,
    time_surface,
    voxel_grid,
)

tonic = pytest.importorskip("tonic")
import tonic.io  # noqa: E402
import tonic.transforms as T  # noqa: E402

SAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, "data", "samples")


def nmnist():
    arr = tonic.io.read_mnist_file(os.path.join(SAMPLES, "nmnist.bin"), dtype=tonic.datasets.NMNIST.dtype)
    return arr, tonic.datasets.NMNIST.sensor_size


def dvxplorer():
    pytest.importorskip("aedat")
    arr = tonic.io.read_aedat4(os.path.join(SAMPLES, "dvxplorer.aedat4"))
    out = np.zeros(len(arr), dtype=[("x", int), ("y", int), ("t", int), ("p", int)])
    for k in ("x", "y", "t", "p"):
        out[k] = arr[k]
    return out, (320, 240, 2)


SOURCES = {"nmnist": nmnist, "dvxplorer": dvxplorer}


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_structured_arrays_round_trip_and_match_our_reader(source):
    arr, size = SOURCES[source]()
    s = EventStream.from_structured(arr, size)
    assert (s.width, s.height) == size[:2] and s.t0_us == int(arr["t"][0])
    back = s.to_structured(arr.dtype)
    assert back.dtype == arr.dtype
    np.testing.assert_array_equal(back, arr)
    ours = load_events(os.path.join(SAMPLES, f"{source}.{'bin' if source == 'nmnist' else 'aedat4'}"),
                       **({"height": 34, "width": 34} if source == "nmnist" else {}))
    for k, v in ours.to_numpy().items():
        np.testing.assert_array_equal(v, s.to_numpy()[k], err_msg=k)


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_event_count_equals_tonic_to_frame(source):
    arr, size = SOURCES[source]()
    s = EventStream.from_structured(arr, size)
    window = 10_000
    frames = T.ToFrame(sensor_size=size, time_window=window)(arr.copy())  # (n, P, H, W)
    assert len(frames) >= 10
    t0 = int(arr["t"][0])
    for i, frame in enumerate(frames):
        ours = np.asarray(event_count(s, t0 + (i + 1) * window - 1, CountConfig(window_us=window)))
        np.testing.assert_array_equal(ours, frame.transpose(1, 2, 0), err_msg=f"frame {i}")


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_time_surface_equals_tonic_to_timesurface(source):
    arr, size = SOURCES[source]()
    s = EventStream.from_structured(arr, size)
    t = arr["t"].astype(np.int64)
    # a dt with no event exactly on a surface time (there the two windows differ by that event)
    dt = next(d for d in range(20_000, 21_000) if not np.isin(t[0] + d * np.arange(1, len(t)), t).any())
    tau = 5_000.0
    surfaces = T.ToTimesurface(sensor_size=size, dt=dt, tau=tau)(arr.copy())  # (n, P, H, W)
    assert len(surfaces) >= 5
    for i, surf in enumerate(surfaces):
        ours = np.asarray(time_surface(s, int(t[0]) + (i + 1) * dt, TimeSurfaceConfig(tau_us=tau)))
        np.testing.assert_allclose(ours, surf.transpose(1, 2, 0), rtol=0, atol=2e-6, err_msg=f"surface {i}")


@pytest.mark.parametrize("source", sorted(SOURCES))
@pytest.mark.parametrize("n_bins", [4, 9])
def test_voxel_grid_matches_tonic_with_one_more_bin(source, n_bins):
    arr, size = SOURCES[source]()
    s = EventStream.from_structured(arr, size)
    t = arr["t"].astype(np.int64)
    tonic_grid = T.ToVoxelGrid(sensor_size=size, n_time_bins=n_bins)(arr.copy())[:, 0]  # (N, H, W)
    span = int(t[-1] - t[0])
    ours = np.asarray(voxel_grid(s, int(t[-1]), VoxelGridConfig(bins=n_bins + 1, window_us=span)))
    expected = tonic_grid.transpose(1, 2, 0).copy()
    first = t == t[0]  # on our window's open end: see the module docstring
    np.add.at(expected[..., 0], (arr["y"][first], arr["x"][first]), -np.where(arr["p"][first] > 0, 1.0, -1.0))
    np.testing.assert_allclose(ours[..., :n_bins], expected, rtol=0, atol=2e-4)
