"""PREI, time surface, counts and voxel grid against float64 NumPy references."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.events import (
    CountConfig, EventStream, PREIConfig, TimeSurfaceConfig, VoxelGridConfig,
    event_count, prei, stack_streams, time_surface, voxel_grid,
)
from eventvla_jax.events.represent import nonzero_percentile, smooth_reflect, gaussian_kernel1d
from tests.events.reference import (
    conv_same_reflect, count_ref, gaussian2d, prei_ref, time_surface_ref, voxel_ref,
)

H, W, CAP = 12, 16, 600
T_END = 50_000

prei_j = jax.jit(functools.partial(prei, local=True), static_argnums=2)
ts_j = jax.jit(functools.partial(time_surface, local=True), static_argnums=2)
count_j = jax.jit(functools.partial(event_count, local=True), static_argnums=2)
voxel_j = jax.jit(functools.partial(voxel_grid, local=True), static_argnums=2)


def random_events(seed, n, hot=True):
    """Random events with duplicates at one hot pixel and events on both window edges."""
    rng = np.random.default_rng(seed)
    x = rng.integers(0, W, n)
    y = rng.integers(0, H, n)
    t = rng.integers(0, 60_000, n)
    if hot:  # many events at one pixel
        x[: n // 5], y[: n // 5] = 3, 7
    t[:3] = [T_END - 40_000, T_END, T_END + 1]  # old edge (out), new edge (in), future (out)
    order = np.argsort(t, kind="stable")
    p = rng.choice([-1, 1], n)
    return x[order], y[order], t[order], p[order]


def stream_of(x, y, t, p):
    return EventStream.from_numpy(x, y, t, p, H, W, capacity=CAP, t0_us=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prei_matches_reference(seed):
    x, y, t, p = random_events(seed, 400)
    got = np.asarray(prei_j(stream_of(x, y, t, p), T_END, None))
    want = prei_ref(x, y, t, H, W, T_END)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-6)
    assert got.dtype == np.float32 and got.shape == (H, W, 3)
    assert got.min() >= 0 and got.max() <= 1


def test_prei_nondefault_config():
    cfg = PREIConfig(window_us=20_000, tau_ins_us=1_000, tau_sal_us=5_000, kappa_ins=2.0,
                     eta=0.3, sigma=1.5, ksize=3, percentile=90.0)
    x, y, t, p = random_events(3, 300)
    got = np.asarray(prei_j(stream_of(x, y, t, p), T_END, cfg))
    want = prei_ref(x, y, t, H, W, T_END, window=20_000, tau_ins=1_000, tau_sal=5_000, kappa_ins=2.0,
                    eta=0.3, sigma=1.5, ksize=3, percentile=90.0)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-6)


def test_window_edges_single_event_and_empty():
    # exactly window_us old: excluded; exactly at t_end: included
    s = stream_of(np.array([1, 2]), np.array([1, 2]), np.array([T_END - 40_000, T_END]), np.array([1, -1]))
    e = np.asarray(prei_j(s, T_END, None))
    assert e[1, 1].sum() == 0
    np.testing.assert_allclose(e[2, 2], [np.tanh(1.0), np.tanh(1 / (0.5 * gaussian2d(1, 5)[2, 2] + 1e-5)), np.tanh(1.0)], rtol=1e-6)
    assert np.count_nonzero(e.sum(-1)) == 1
    c = np.asarray(count_j(s, T_END, None))
    assert c.sum() == 1 and c[2, 2, 0] == 1  # OFF channel
    # empty window (all events in the future) and an empty stream
    for st, te in [(s, T_END - 45_000), (EventStream.empty(H, W, CAP), T_END)]:
        for f in (prei_j, ts_j, count_j, voxel_j):
            assert float(jnp.abs(f(st, te, None)).sum()) == 0.0


def test_padding_never_counts():
    x, y, t, p = random_events(4, 50)
    a = stream_of(x, y, t, p)
    b = EventStream.from_numpy(x, y, t, p, H, W, capacity=50, t0_us=0)
    for f in (prei, time_surface, event_count, voxel_grid):
        np.testing.assert_array_equal(np.asarray(f(a, T_END)), np.asarray(f(b, T_END)))


@pytest.mark.parametrize("seed", [0, 5])
def test_baselines_match_reference(seed):
    x, y, t, p = random_events(seed, 400)
    s = stream_of(x, y, t, p)
    np.testing.assert_allclose(np.asarray(ts_j(s, T_END, None)), time_surface_ref(x, y, t, p, H, W, T_END), rtol=1e-5, atol=1e-7)
    tcfg = TimeSurfaceConfig(tau_us=5_000, window_us=20_000)
    np.testing.assert_allclose(np.asarray(ts_j(s, T_END, tcfg)), time_surface_ref(x, y, t, p, H, W, T_END, tau=5_000, window=20_000), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(count_j(s, T_END, None)), count_ref(x, y, t, p, H, W, T_END))
    np.testing.assert_array_equal(np.asarray(count_j(s, T_END, CountConfig(10_000))), count_ref(x, y, t, p, H, W, T_END, 10_000))
    np.testing.assert_allclose(np.asarray(voxel_j(s, T_END, None)), voxel_ref(x, y, t, p, H, W, T_END), rtol=1e-5, atol=1e-5)
    vcfg = VoxelGridConfig(bins=3, window_us=25_000)
    np.testing.assert_allclose(np.asarray(voxel_j(s, T_END, vcfg)), voxel_ref(x, y, t, p, H, W, T_END, 3, 25_000), rtol=1e-5, atol=1e-5)


def test_vmap_over_streams_and_end_times_equals_loop():
    streams = [stream_of(*random_events(s, 300)) for s in range(3)]
    batch = stack_streams(streams)
    ends = jnp.array([20_000, 35_000, T_END], jnp.int32)
    for f in (prei, time_surface, event_count, voxel_grid):
        fl = functools.partial(f, local=True)
        vb = np.asarray(jax.jit(jax.vmap(fl, in_axes=(0, None)))(batch, T_END))
        vt = np.asarray(jax.jit(jax.vmap(fl, in_axes=(None, 0)))(streams[0], ends))
        for i, s in enumerate(streams):
            np.testing.assert_allclose(vb[i], np.asarray(f(s, T_END)), rtol=1e-6, atol=1e-6)
        for i, te in enumerate(ends):
            np.testing.assert_allclose(vt[i], np.asarray(f(streams[0], int(te))), rtol=1e-6, atol=1e-6)


def test_smoothing_and_percentile_helpers():
    rng = np.random.default_rng(0)
    img = rng.random((9, 7))
    np.testing.assert_allclose(np.asarray(smooth_reflect(jnp.asarray(img, jnp.float32), 1.3, 5)),
                               conv_same_reflect(img, gaussian2d(1.3, 5)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.outer(gaussian_kernel1d(1.0, 5), gaussian_kernel1d(1.0, 5)), gaussian2d(1.0, 5))
    counts = rng.integers(0, 4, (10, 10)) * (rng.random((10, 10)) < 0.3)
    nz = counts[counts > 0]
    for q in (50.0, 98.0, 100.0):
        np.testing.assert_allclose(float(nonzero_percentile(jnp.asarray(counts, jnp.float32), q)), np.percentile(nz, q), rtol=1e-6)
    assert float(nonzero_percentile(jnp.zeros((4, 4)), 98.0)) == 0.0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda s: prei(s, jnp.array([1, 2])), "must be a scalar"),
        (lambda s: prei(s, float("nan")), "finite integral"),
        (lambda s: prei(s, 2.5), "finite integral"),
        (lambda s: prei(s, 2**33), "outside int32"),
        (lambda s: prei(s, 10, TimeSurfaceConfig()), "expected a PREIConfig"),
        (lambda s: prei({"x": 1}, 10), "expected an EventStream"),
        (lambda s: PREIConfig(ksize=4), "odd"),
        (lambda s: PREIConfig(tau_ins_us=0), "positive"),
        (lambda s: PREIConfig(percentile=0), "percentile"),
        (lambda s: VoxelGridConfig(bins=1), "bins"),
        (lambda s: TimeSurfaceConfig(tau_us=-1), "tau_us"),
    ],
)
def test_bad_input_raises(call, match):
    s = stream_of(*random_events(0, 20))
    with pytest.raises(ValueError, match=match):
        call(s)


@pytest.mark.parametrize("shape, density", [((1, 1), 1.0), ((3, 5), 0.2), ((40, 60), 0.01), ((40, 60), 0.9)])
def test_nonzero_percentile_top_k_matches_numpy(shape, density):
    rng = np.random.default_rng(int(density * 100))
    counts = rng.integers(1, 50, shape) * (rng.random(shape) < density)
    nz = counts[counts > 0]
    for q in (0.5, 50.0, 90.0, 98.0, 99.9, 100.0):
        want = np.percentile(nz, q) if nz.size else 0.0
        got = float(nonzero_percentile(jnp.asarray(counts, jnp.float32), q))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_end_time_is_absolute_unless_local_is_asked_for():
    x, y, t, p = random_events(6, 300)
    t0 = 1_000_000  # a stream whose origin is 1 s into the recording; absolute times stay below 2**31
    s = EventStream.from_numpy(x, y, t + t0, p, H, W, capacity=CAP, t0_us=t0)
    want = prei_ref(x, y, t, H, W, T_END)
    for f in (prei, time_surface, event_count, voxel_grid):
        np.testing.assert_array_equal(np.asarray(f(s, t0 + T_END)), np.asarray(f(s, T_END, local=True)))
    np.testing.assert_allclose(np.asarray(prei(s, t0 + T_END)), want, rtol=2e-5, atol=2e-6)
    hour = 3_600_000_000  # far beyond int32: absolute end times are converted exactly on the host
    s_h = EventStream.from_numpy(x, y, t + hour, p, H, W, capacity=CAP, t0_us=hour)
    np.testing.assert_allclose(np.asarray(prei(s_h, hour + T_END)), want, rtol=2e-5, atol=2e-6)
    with pytest.raises(ValueError, match=r"\(absolute\) is outside int32 .*t0_us=3600000000"):
        prei(s_h, T_END)
    with pytest.raises(ValueError, match=r"inside jit / vmap .*local=True"):
        jax.jit(prei)(s, T_END)
