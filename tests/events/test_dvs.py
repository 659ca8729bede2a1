"""DVS emulator against float64 NumPy references (tests of eventvla_jax.events.dvs)."""
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.events.dvs import (
    NO_EVENT_US, DVSConfig, dvs, dvs_prei, dvs_prei_history, init_sensor,
)
from eventvla_jax.events.represent import PREIConfig, prei

T, H, W = 8, 16, 16
REC601 = np.array([0.299, 0.587, 0.114])

CFG_CLEAN = DVSConfig(noise=False, lowpass=False, refractory_us=0.0, capacity=8192,
                      max_events_per_pixel_step=16)
CFG_REFR = dataclasses.replace(CFG_CLEAN, refractory_us=500.0)
CFG_LP = dataclasses.replace(CFG_REFR, lowpass=True)
CFG_NOISE = DVSConfig(noise=True, leak_rate_hz=4.0, shot_noise_rate_hz=20.0, capacity=8192,
                      max_events_per_pixel_step=16)
PCFG = PREIConfig(window_us=10_000.0)

prei_j = jax.jit(functools.partial(prei, local=True), static_argnums=2)
prei_hist_j = jax.jit(jax.vmap(functools.partial(prei, local=True), in_axes=(None, 0, None)), static_argnums=2)


# ------------------------------------------------------------------ helpers
def smooth_video(seed, t=T, channels=3, lo=0.03, hi=0.97):
    """Random translating sum of sinusoids, (t, H, W, channels) float32 in [lo, hi]."""
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    vid = np.zeros((t, H, W))
    for _ in range(4):
        fx, fy = rng.uniform(-0.25, 0.25, 2)
        vx, vy = rng.uniform(-1.5, 1.5, 2)
        ph = rng.uniform(0, 2 * np.pi)
        for k in range(t):
            vid[k] += np.sin(2 * np.pi * (fx * (xx - vx * k) + fy * (yy - vy * k)) + ph)
    vid = (vid - vid.min()) / (vid.max() - vid.min())
    vid = lo + (hi - lo) * vid
    if channels == 1:
        return vid[..., None].astype(np.float32)
    tint = rng.uniform(0.8, 1.0, 3)
    return np.clip(vid[..., None] * tint, 0, 1).astype(np.float32)


def random_times(seed, t=T, lo=1000, hi=4000, t0=5000):
    rng = np.random.default_rng(seed)
    return (t0 + np.concatenate([[0], np.cumsum(rng.integers(lo, hi, t - 1))])).astype(np.int32)


def luma64(frames):
    f = np.asarray(frames, np.float64)
    return f[..., 0] if f.shape[-1] == 1 else f @ REC601


def events_of(stream):
    v = np.asarray(stream.valid)
    return {k: np.asarray(getattr(stream, k))[v] for k in ("x", "y", "t", "p")}


def per_pixel(ev):
    out = {}
    for x, y, t, p in zip(ev["x"], ev["y"], ev["t"], ev["p"]):
        out.setdefault((int(y), int(x)), []).append((int(t), int(p)))
    return out


def crossing_interval(a, b, level, sign, dt):
    """Sub-interval of [0, dt] where the linear path a -> b is >= level (sign +1)
    or <= level (sign -1); None if empty."""
    if sign < 0:
        a, b, level = -a, -b, -level
    if a >= level and b >= level:
        return 0.0, dt
    if a >= level > b:
        return 0.0, (a - level) / (a - b) * dt
    if a < level <= b:
        return (level - a) / (b - a) * dt, dt
    return None


def reference_events(frames, ts, state0, cfg):
    """Noise-free float64 reference of the documented model, event by event."""
    lum = luma64(frames)
    logs = np.log(lum + cfg.log_eps)
    th_on = np.asarray(state0.theta_on, np.float64)
    th_off = np.asarray(state0.theta_off, np.float64)
    R = cfg.refractory_us
    events = {}
    for i in range(H):
        for j in range(W):
            m = logs[0, i, j]
            lp = logs[0, i, j]
            t_last = None
            evs = []
            for k in range(1, len(ts)):
                ta, tb = int(ts[k - 1]), int(ts[k])
                dt = float(tb - ta)
                target = logs[k, i, j]
                if cfg.lowpass:
                    g = (lum[k, i, j] + cfg.lowpass_intensity_offset) / (1 + cfg.lowpass_intensity_offset)
                    a = 1 - math.exp(-2 * math.pi * cfg.lowpass_cutoff_hz * g * dt * 1e-6)
                    new_lp = lp + a * (target - lp)
                else:
                    new_lp = target
                while True:
                    earliest = 0.0 if t_last is None else max(0.0, t_last + R - ta)
                    best = None
                    for sign, th in ((1, th_on[i, j]), (-1, th_off[i, j])):
                        iv = crossing_interval(lp - m, new_lp - m, sign * th, sign, dt)
                        if iv is None:
                            continue
                        tau = max(iv[0], earliest)
                        if tau <= iv[1] and (best is None or tau < best[0]):
                            best = (tau, sign, th)
                    if best is None:
                        break
                    tau, sign, th = best
                    t_ev = ta + math.ceil(tau)
                    evs.append((t_ev, sign))
                    m += sign * th
                    t_last = t_ev
                lp = new_lp
            if evs:
                events[(i, j)] = evs
    return events


def compare_pixel_events(got, ref, tol_us=1, max_bad_frac=0.01):
    keys = set(got) | set(ref)
    bad = 0
    for key in keys:
        a, b = got.get(key, []), ref.get(key, [])
        if len(a) != len(b) or any(pa != pb or abs(ta - tb) > tol_us for (ta, pa), (tb, pb) in zip(a, b)):
            bad += 1
    assert bad <= max_bad_frac * H * W, f"{bad} of {H * W} pixels differ from the reference"


KEY = jax.random.PRNGKey(3)


# -------------------------------------------------------------------- tests
def test_constant_frames_give_no_events():
    frames = np.broadcast_to(smooth_video(0)[:1], (T, H, W, 3))
    ts = random_times(0)
    for cfg in (CFG_REFR, CFG_LP):
        ev, nd, st = dvs(frames, ts, cfg, key=KEY)
        assert int(ev.num_valid()) == 0 and int(nd) == 0
        assert int(st.t_frame) == int(ts[-1])
        assert np.all(np.asarray(st.t_last_event) == NO_EVENT_US)
        # padding convention of an empty stream
        assert np.all(np.asarray(ev.x) == 0) and np.all(np.asarray(ev.p) == 1)


def test_moving_bright_bar_on_leading_off_trailing_edge():
    lo, hi, width = 0.2, 0.8, 4
    frames = np.full((T, H, W, 3), lo, np.float32)
    for k in range(T):
        frames[k, :, 2 + k : 2 + k + width] = hi
    ts = np.arange(T, dtype=np.int32) * 10_000
    ev, nd, st = dvs(frames, ts, CFG_REFR, key=KEY)
    assert int(nd) == 0
    e = events_of(ev)
    assert len(e["t"]) > 0
    th_on, th_off = np.asarray(st.theta_on), np.asarray(st.theta_off)
    dl = np.log(hi + 1e-3) - np.log(lo + 1e-3)
    for k in range(1, T):
        sel = (e["t"] > ts[k - 1]) & (e["t"] <= ts[k])
        lead, trail = 2 + k + width - 1, 2 + k - 1  # column entered / left by the bar
        on, off = sel & (e["p"] == 1), sel & (e["p"] == -1)
        assert set(e["x"][on]) == {lead} and set(e["x"][off]) == {trail}
        # every row, floor(change / theta) events (refractory delays fit in the
        # interval); a trailing pixel that the bar entered during the video
        # memorised only n_on * theta_on of the step on the way up
        t_on = th_on.astype(np.float64)
        exp_on = np.floor(dl / t_on[:, lead]).sum()
        entered = k > width
        up = np.floor(dl / t_on[:, trail]) * t_on[:, trail] if entered else dl
        exp_off = np.floor(up / th_off[:, trail].astype(np.float64)).sum()
        assert on.sum() == exp_on and off.sum() == exp_off


def _two_level_video(seed):
    """Frame 0, then one random per-pixel change held for the remaining frames."""
    rng = np.random.default_rng(seed)
    f0 = rng.uniform(0.05, 0.95, (H, W, 1))
    f1 = np.clip(f0 * np.exp(rng.uniform(-1.8, 1.8, (H, W, 1))), 0.0, 1.0)
    frames = np.concatenate([f0[None], np.broadcast_to(f1, (T - 1, H, W, 1))]).astype(np.float32)
    return frames, np.arange(T, dtype=np.int32) * 7_000 + 1_000


def test_counts_and_timestamps_two_level():
    frames, ts = _two_level_video(1)
    ev, nd, st = dvs(frames, ts, CFG_CLEAN, key=KEY)
    assert int(nd) == 0
    logs = np.log(luma64(frames) + CFG_CLEAN.log_eps)
    dl = logs[1] - logs[0]
    th = np.where(dl > 0, np.asarray(st.theta_on, np.float64), np.asarray(st.theta_off, np.float64))
    ratio = np.abs(dl) / th
    n_ref = np.floor(ratio).astype(int)
    ok = np.abs(ratio - np.round(ratio)) > 1e-4  # skip float32 ties with an integer
    assert ok.mean() > 0.98
    e = events_of(ev)
    assert np.all(np.diff(e["t"]) >= 0)
    assert np.all((e["t"] > ts[0]) & (e["t"] <= ts[1]))  # nothing after the change
    counts = np.zeros((H, W), int)
    np.add.at(counts, (e["y"], e["x"]), 1)
    assert np.array_equal(counts[ok], n_ref[ok])
    assert n_ref.max() >= 5
    # polarity and crossing times: ceil(t0 + j * theta / |dl| * dt), j = 1..n
    dt = float(ts[1] - ts[0])
    pix = per_pixel(e)
    n_exact = n_total = 0
    for (i, j), evs in pix.items():
        if not ok[i, j]:
            continue
        t_ref = ts[0] + np.ceil(np.arange(1, n_ref[i, j] + 1) * th[i, j] / abs(dl[i, j]) * dt)
        t_got = np.array([t for t, _ in evs])
        assert all(p == np.sign(dl[i, j]) for _, p in evs)
        assert np.max(np.abs(t_got - t_ref)) <= 1
        n_exact += int(np.sum(t_got == t_ref))
        n_total += len(t_got)
    assert n_exact >= 0.98 * n_total
    # the memorised level moved by n * theta
    ref_expect = logs[0] + np.sign(dl) * n_ref * th
    assert np.allclose(np.asarray(st.ref_log)[ok], ref_expect[ok], atol=1e-4)


def test_per_pixel_cap_is_counted():
    frames, ts = _two_level_video(1)
    cfg = dataclasses.replace(CFG_CLEAN, max_events_per_pixel_step=2)
    ev, nd, st = dvs(frames, ts, cfg, key=KEY)
    full, nd_full, st_full = dvs(frames, ts, CFG_CLEAN, key=KEY)
    assert int(nd_full) == 0
    c_full = np.zeros((H, W), int)
    e_full = events_of(full)
    np.add.at(c_full, (e_full["y"], e_full["x"]), 1)
    e = events_of(ev)
    c = np.zeros((H, W), int)
    np.add.at(c, (e["y"], e["x"]), 1)
    assert np.array_equal(c, np.minimum(c_full, 2))
    assert int(nd) == int(np.maximum(c_full - 2, 0).sum()) > 0
    assert int(st.n_capped) == int(nd) and int(st_full.n_capped) == 0
    # the fused path reports its cap losses in the state
    _, st_fused = dvs_prei_history(frames, ts, ts[-1:], cfg, PCFG, key=KEY)
    assert int(st_fused.n_capped) == int(nd)
    # the level still moves by all crossings, so no event is emitted late
    assert np.allclose(np.asarray(st.ref_log), np.asarray(st_full.ref_log), atol=1e-5)
    assert np.all(e["t"] <= ts[1])


@pytest.mark.parametrize("cfg", [CFG_REFR, CFG_LP], ids=["refractory", "lowpass"])
def test_matches_float64_reference(cfg):
    frames, ts = smooth_video(2), random_times(2)
    ev, nd, st = dvs(frames, ts, cfg, key=KEY)
    assert int(nd) == 0
    st0 = init_sensor(KEY, frames[0], ts[0], cfg)
    assert np.array_equal(np.asarray(st0.theta_on), np.asarray(st.theta_on))
    e = events_of(ev)
    assert len(e["t"]) > 300
    assert np.all(np.diff(e["t"]) >= 0)
    ref = reference_events(frames, ts, st0, cfg)
    compare_pixel_events(per_pixel(e), ref)
    # the refractory rule: consecutive events of a pixel are >= R apart,
    # and the rule is exercised (some events were delayed onto t_last + R)
    gaps = np.concatenate([np.diff([t for t, _ in v]) for v in per_pixel(e).values() if len(v) > 1])
    assert gaps.min() >= cfg.refractory_us
    if not cfg.lowpass:  # the filter smooths the video too much for delays
        assert np.sum(gaps == cfg.refractory_us) > 10


def test_refractory_delays_second_crossing():
    st0 = init_sensor(KEY, np.full((H, W, 1), 0.3, np.float32), 0, CFG_REFR)
    th = np.asarray(st0.theta_on, np.float64)
    # a jump of 2.5 theta within 600 µs: crossings at 240 and 480 µs
    l0 = np.log(0.3 + 1e-3)
    f1 = np.exp(l0 + 2.5 * th) - 1e-3
    assert f1.max() <= 1.0
    frames = np.concatenate([np.full((1, H, W, 1), 0.3), np.broadcast_to(f1[None, ..., None], (T - 1, H, W, 1))])
    ts = np.array([0, 600, 1200, 2000, 3000, 4000, 5000, 6000], np.int32)
    # without refractory the second event is at 480 µs; with R = 500 µs it is
    # delayed (not lost) to 240 + 500 = 740 µs, in the next frame interval
    for cfg, second in ((CFG_CLEAN, 480), (CFG_REFR, 740)):
        ev, nd, _ = dvs(frames.astype(np.float32), ts, cfg, key=KEY)
        pix = per_pixel(events_of(ev))
        assert len(pix) == H * W
        for evs in pix.values():
            assert [p for _, p in evs] == [1, 1]
            t1, t2 = evs[0][0], evs[1][0]
            assert abs(t1 - 240) <= 1 and abs(t2 - second) <= 1


def test_capacity_overflow_counted():
    frames, ts = smooth_video(2), random_times(2)
    full, nd_full, _ = dvs(frames, ts, CFG_REFR, key=KEY)
    n = int(full.num_valid())
    assert int(nd_full) == 0 and n > 100
    cfg = dataclasses.replace(CFG_REFR, capacity=100)
    with pytest.warns(RuntimeWarning, match="beyond capacity=100"):
        ev, nd, st = dvs(frames, ts, cfg, key=KEY)
    assert ev.capacity == 100 and int(ev.num_valid()) == 100
    assert int(nd) == n - 100
    for k in ("x", "y", "t", "p"):
        assert np.array_equal(np.asarray(getattr(ev, k)), np.asarray(getattr(full, k))[:100])
    # padding convention on the large stream
    v = np.asarray(full.valid)
    assert not v[n:].any() and v[:n].all()
    assert np.all(np.asarray(full.t)[n:] == np.asarray(full.t)[n - 1])
    assert np.all(np.asarray(full.x)[n:] == 0) and np.all(np.asarray(full.p)[n:] == 1)


def test_thresholds_statistics():
    cfg = DVSConfig()
    st = init_sensor(jax.random.PRNGKey(0), np.full((128, 128, 3), 0.5, np.float32), 0, cfg)
    for th in (np.asarray(st.theta_on), np.asarray(st.theta_off)):
        assert abs(th.mean() - 0.2) < 0.002 and abs(th.std() - 0.03) < 0.002
        assert th.min() >= cfg.threshold_min
    assert not np.array_equal(np.asarray(st.theta_on), np.asarray(st.theta_off))
    # leak phase: memorised level within one ON threshold below the first log frame
    l0 = np.log(0.5 + cfg.log_eps)
    off = l0 - np.asarray(st.ref_log)
    assert np.all(off >= 0) and np.all(off <= np.asarray(st.theta_on)) and off.std() > 0.02
    clip = init_sensor(jax.random.PRNGKey(0), np.full((8, 8, 1), 0.5, np.float32), 0,
                       DVSConfig(threshold_sigma=1.0, threshold_min=0.05))
    assert np.asarray(clip.theta_on).min() == pytest.approx(0.05)


def test_noise_rates_and_reproducibility():
    gray = 0.5
    frames = np.full((T, H, W, 3), gray, np.float32)
    ts = np.arange(T, dtype=np.int32) * 100_000
    ev, nd, st = dvs(frames, ts, CFG_NOISE, key=KEY)
    assert int(nd) == 0
    e = events_of(ev)
    assert np.all(np.diff(e["t"]) >= 0)
    cfg = CFG_NOISE
    dt = 0.1
    base = 0.5 * cfg.shot_noise_rate_hz * (1 - (1 - cfg.shot_noise_bright_factor) * gray)
    th_on, th_off = np.asarray(st.theta_on, np.float64), np.asarray(st.theta_off, np.float64)
    p_on = 1 - np.exp(-base * cfg.threshold_on / th_on * dt)
    p_off = 1 - np.exp(-base * cfg.threshold_off / th_off * dt)
    n_int = T - 1
    exp_off = n_int * p_off.sum()
    exp_on = n_int * p_on.sum() + cfg.leak_rate_hz * dt * n_int * H * W
    n_on, n_off = int(np.sum(e["p"] == 1)), int(np.sum(e["p"] == -1))
    assert 0.88 * exp_off < n_off < 1.08 * exp_off
    assert 0.88 * exp_on < n_on < 1.08 * exp_on
    # reproducible from the key, different for another key
    ev2, _, st2 = dvs(frames, ts, CFG_NOISE, key=KEY)
    for k in ("x", "y", "t", "p", "valid"):
        assert np.array_equal(np.asarray(getattr(ev, k)), np.asarray(getattr(ev2, k)))
    ev3, _, _ = dvs(frames, ts, CFG_NOISE, key=jax.random.PRNGKey(4))
    assert not np.array_equal(np.asarray(ev.t), np.asarray(ev3.t))
    # the same frames without noise give nothing
    assert int(dvs(frames, ts, CFG_REFR, key=KEY)[0].num_valid()) == 0


def test_state_continuation_matches_one_call():
    frames, ts = smooth_video(5), random_times(5)
    full, nd, st_full = dvs(frames, ts, CFG_NOISE, key=KEY)
    a, nd_a, st_a = dvs(frames[:4], ts[:4], CFG_NOISE, key=KEY)
    b, nd_b, st_b = dvs(frames[4:], ts[4:], CFG_NOISE, state=st_a)
    ea, eb, ef = events_of(a), events_of(b), events_of(full)
    assert len(ea["t"]) > 0 and len(eb["t"]) > 0
    for k in ("x", "y", "t", "p"):
        assert np.array_equal(np.concatenate([ea[k], eb[k]]), ef[k])
    assert int(nd_a) + int(nd_b) == int(nd)
    for f in ("ref_log", "lp_log", "t_last_event", "t_frame"):
        assert np.allclose(np.asarray(getattr(st_b, f)), np.asarray(getattr(st_full, f)), atol=1e-5)


def _check_fused(frames, ts, cfg, key):
    t_ends = np.array([ts[-1], ts[-2] + 700, ts[3]], np.int32)
    ev, nd, st = dvs(frames, ts, cfg, key=key)
    assert int(nd) == 0 and int(ev.num_valid()) > 50
    want = np.asarray(prei_hist_j(ev, jnp.asarray(t_ends), PCFG))
    got, st2 = dvs_prei_history(frames, ts, t_ends, cfg, PCFG, key=key)
    assert got.shape == (3, H, W, 3)
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-5, rtol=0)
    assert want[..., 0].max() > 0.1 and want[1, ..., 2].max() > 0.5
    np.testing.assert_allclose(np.asarray(st2.ref_log), np.asarray(st.ref_log), atol=1e-6)
    return ev, st


@pytest.mark.parametrize("which", ["clean", "refractory", "noise"])
def test_fused_prei_equals_prei_of_events(which):
    if which == "clean":
        frames, ts, cfg = smooth_video(6, channels=1), random_times(6), CFG_CLEAN
    elif which == "refractory":
        frames, ts, cfg = smooth_video(6), random_times(6), CFG_REFR
    else:
        frames, ts, cfg = smooth_video(6), random_times(6), CFG_NOISE
    ev, st = _check_fused(frames, ts, cfg, KEY)
    if which == "refractory":
        # the single-end wrapper, default end = last frame time
        got, _ = dvs_prei(frames, ts, cfg=cfg, prei_cfg=PCFG, key=KEY)
        np.testing.assert_allclose(np.asarray(got), np.asarray(prei_j(ev, int(ts[-1]), PCFG)), atol=1e-5, rtol=0)


def test_vmap_matches_loop():
    vids = np.stack([smooth_video(s) for s in (7, 8, 9)])
    ts = random_times(7)
    keys = jax.random.split(jax.random.PRNGKey(11), 3)
    f = jax.jit(jax.vmap(lambda fr, k: dvs(fr, ts, CFG_NOISE, key=k)))
    evb, ndb, stb = f(jnp.asarray(vids), keys)
    for b in range(3):
        ev, nd, st = dvs(vids[b], ts, CFG_NOISE, key=keys[b])
        assert int(ndb[b]) == int(nd)
        for k in ("x", "y", "t", "p", "valid"):
            assert np.array_equal(np.asarray(getattr(evb, k))[b], np.asarray(getattr(ev, k)))
        assert np.array_equal(np.asarray(stb.ref_log)[b], np.asarray(st.ref_log))


def test_bad_inputs_raise():
    frames, ts = smooth_video(0), random_times(0)
    bad = [
        (dict(frames=frames[0]), "shape"),
        (dict(frames=frames[..., :2]), "channels"),
        (dict(frames=(frames * 255).astype(np.uint8)), "floating"),
        (dict(frames=frames * 2.0), r"\[0, 1\]"),
        (dict(frames=np.where(frames > 0.5, np.nan, frames)), "non-finite"),
        (dict(ts_us=ts[:-1]), "shape"),
        (dict(ts_us=ts[::-1].copy()), "increasing"),
        (dict(ts_us=ts + 0.5), "integral"),
        (dict(ts_us=ts - 10_000), r"\[0, 2\*\*31"),
        (dict(cfg=PREIConfig()), "DVSConfig"),
        (dict(key=None), "key is required"),
        (dict(key=np.zeros(3, np.uint32)), "key"),
        (dict(frames=frames[:1], ts_us=ts[:1]), "at least 2 frames"),
    ]
    for kw, msg in bad:
        args = dict(frames=frames, ts_us=ts, cfg=CFG_REFR, key=KEY)
        args.update(kw)
        with pytest.raises(ValueError, match=msg):
            dvs(args.pop("frames"), args.pop("ts_us"), **args)
    st = init_sensor(KEY, frames[0], ts[0], CFG_REFR)
    with pytest.raises(ValueError, match="not both"):
        dvs(frames, ts + 100_000, CFG_REFR, key=KEY, state=st)
    with pytest.raises(ValueError, match="later than"):
        dvs(frames, ts, CFG_REFR, state=st)
    with pytest.raises(ValueError, match="shape"):
        dvs(frames[:, :8], ts + 100_000, CFG_REFR, state=st)
    with pytest.raises(ValueError, match="DVSState"):
        dvs(frames, ts + 100_000, CFG_REFR, state={"ref_log": 0})
    with pytest.raises(ValueError, match="t_ends"):
        dvs_prei_history(frames, ts, np.zeros((2, 2), np.int32), CFG_REFR, key=KEY)
    with pytest.raises(ValueError, match="t_end_us"):
        dvs_prei(frames, ts, 1.5, CFG_REFR, key=KEY)
    with pytest.raises(ValueError, match="prei_cfg"):
        dvs_prei(frames, ts, None, CFG_REFR, prei_cfg=CFG_REFR, key=KEY)
    with pytest.raises(ValueError, match="first_frame"):
        init_sensor(KEY, frames, 0, CFG_REFR)
    for kw, msg in [
        (dict(threshold_on=-0.1), "threshold_on"),
        (dict(threshold_sigma=float("nan")), "finite"),
        (dict(refractory_us=-1.0), "refractory_us"),
        (dict(noise=1), "bool"),
        (dict(capacity=0), "capacity"),
        (dict(max_events_per_pixel_step=2.0), "max_events_per_pixel_step"),
        (dict(luma_weights=(0.5, 0.5, 0.5)), "luma_weights"),
        (dict(leak_rate_hz="1"), "number"),
    ]:
        with pytest.raises(ValueError, match=msg):
            DVSConfig(**kw)


def test_capacity_overflow_is_reported_in_the_state_and_warned():
    frames, ts = smooth_video(2), random_times(2)
    full, _, st_full = dvs(frames, ts, CFG_REFR, key=KEY)
    n = int(full.num_valid())
    assert int(st_full.n_overflow) == 0
    cfg = dataclasses.replace(CFG_REFR, capacity=100)
    with pytest.warns(RuntimeWarning, match=rf"dropped {n - 100} of {n} events .*capacity=100"):
        ev, nd, st = dvs(frames, ts, cfg, key=KEY)
    assert int(st.n_overflow) == n - 100 == int(nd) - int(st.n_capped)  # the count is in the result
    # under jit nothing can be warned; the state still carries the count
    _, _, st_j = jax.jit(lambda f: dvs(f, ts, cfg, key=KEY))(frames)
    assert int(st_j.n_overflow) == n - 100


@pytest.mark.slow  # ~30-40 s on 2 cores; overlapping coverage stays in the default run
def test_bench_sizes_the_event_list_to_hold_every_event():
    from eventvla_jax.events.scenes import list_capacity, moving_scene_frames

    frames, ts = moving_scene_frames(6, 16, 16)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    cap = list_capacity(frames, ts, keys)
    cfg = DVSConfig(capacity=cap)
    f, t = jnp.asarray(frames), jnp.asarray(ts)
    counts = [int(dvs(f, t, cfg, key=k)[0].num_valid()) for k in keys]
    assert max(counts) == cap  # exactly the fullest video's events
    for k in keys:
        assert int(dvs(f, t, cfg, key=k)[2].n_overflow) == 0
