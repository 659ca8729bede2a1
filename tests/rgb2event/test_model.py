"""The U-Net predictors, Eq. 17's loss, the data pipeline and causality (no frame after t leaks in)."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.events import DVSConfig
from eventvla_jax.rgb2event import (DataConfig, UNet, UNetConfig, causal_windows, emulate_targets,
                                    make_event_source, new_simulator, predict, sample_batch, sim_loss, split_ids,
                                    synthetic_source, window_indices)


def ref_sim_loss(p, t, l1=1.0, lg=0.2):
    p, t = p.astype(np.float64), t.astype(np.float64)
    n = p.size
    a = sum(abs(p.flat[i] - t.flat[i]) for i in range(n)) / n
    b, h, w, c = p.shape
    dx = [abs((p[q, i, j + 1, k] - p[q, i, j, k]) - (t[q, i, j + 1, k] - t[q, i, j, k]))
          for q in range(b) for i in range(h) for j in range(w - 1) for k in range(c)]
    dy = [abs((p[q, i + 1, j, k] - p[q, i, j, k]) - (t[q, i + 1, j, k] - t[q, i, j, k]))
          for q in range(b) for i in range(h - 1) for j in range(w) for k in range(c)]
    return l1 * a + lg * (np.mean(dx) + np.mean(dy))


def test_sim_loss_vs_numpy():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (2, 6, 7, 3)).astype(np.float32)
    t = rng.uniform(0, 1, (2, 6, 7, 3)).astype(np.float32)
    loss, parts = sim_loss(jnp.asarray(p), jnp.asarray(t))
    assert float(loss) == pytest.approx(ref_sim_loss(p, t), rel=1e-5)
    assert float(loss) == pytest.approx(float(parts["l1"]) + 0.2 * float(parts["grad"]), rel=1e-6)
    assert float(sim_loss(jnp.asarray(t), jnp.asarray(t))[0]) == 0.0
    with pytest.raises(ValueError, match="B, H, W, C"):
        sim_loss(jnp.asarray(p), jnp.asarray(t[..., :2]))


def test_shapes_range_and_batch_independence(tiny_cfg, tiny_model):
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, (3, 4, 32, 32, 3)).astype(np.float32)
    out = predict(tiny_model, x)
    assert out["prei"].shape == (3, 32, 32, 3) and out["ts"].shape == (3, 32, 32, 2)
    for v in out.values():
        v = np.asarray(v)
        assert v.dtype == np.float32 and np.all(v >= 0) and np.all(v <= 1) and np.all(np.isfinite(v))
    # GroupNorm, no batch statistics: sample 0 does not depend on the other samples
    x2 = x.copy()
    x2[1:] = rng.uniform(0, 1, x2[1:].shape)
    out2 = predict(tiny_model, x2)
    np.testing.assert_array_equal(np.asarray(out["prei"][0]), np.asarray(out2["prei"][0]))
    # the two predictors are independent networks
    assert set(tiny_model.prei.__dict__) == set(tiny_model.ts.__dict__)
    assert tiny_model.prei.head.kernel.shape[-1] == 3 and tiny_model.ts.head.kernel.shape[-1] == 2


def test_unet_validation():
    from flax import nnx

    with pytest.raises(ValueError, match="history"):
        UNetConfig(history=0)
    net = UNet(UNetConfig(history=2, features=4, levels=2, groups=2), 1, rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match=r"\(B, 2, H, W, 3\)"):
        net(jnp.zeros((1, 3, 8, 8, 3)))
    with pytest.raises(ValueError, match="divisible"):
        net(jnp.zeros((1, 2, 9, 8, 3)))


def test_window_builder_is_causal():
    for h in (1, 4):
        for t in range(12):
            idx = np.asarray(window_indices(t, h))
            assert idx.shape == (h,) and idx.max() == t and np.all(idx <= t) and np.all(np.diff(idx) >= 0)
            assert np.array_equal(idx, np.maximum(np.arange(t - h + 1, t + 1), 0))
    frames = jnp.arange(6, dtype=jnp.float32)[:, None, None, None] * jnp.ones((6, 2, 2, 3))
    w = np.asarray(causal_windows(frames, 3))[:, :, 0, 0, 0]
    np.testing.assert_array_equal(w, [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]])


def test_output_at_t_ignores_future_frames(tiny_model):
    """Change every control frame after t: the window at t, and so the prediction, are unchanged;
    changing frame t itself does change the prediction (the test can fail)."""
    rng = np.random.default_rng(2)
    video = rng.uniform(0, 1, (9, 32, 32, 3)).astype(np.float32)
    t = 5
    future = video.copy()
    future[t + 1:] = rng.uniform(0, 1, future[t + 1:].shape)
    now = video.copy()
    now[t] = rng.uniform(0, 1, now[t].shape)
    wins = [causal_windows(jnp.asarray(v), 4)[t] for v in (video, future, now)]
    outs = predict(tiny_model, jnp.stack(wins))
    for k in ("prei", "ts"):
        np.testing.assert_array_equal(np.asarray(outs[k][0]), np.asarray(outs[k][1]))
        assert np.max(np.abs(np.asarray(outs[k][0]) - np.asarray(outs[k][2]))) > 1e-4


def test_event_source_learned_is_causal_and_matches_predict(tiny_cfg, tiny_model):
    src = make_event_source("learned_prei", model=tiny_model)
    assert src.channels == 3 and src.history == 4
    rng = np.random.default_rng(3)
    video = rng.uniform(0, 1, (6, 32, 32, 3)).astype(np.float32)
    step = jax.jit(src.step)
    carry = src.init(None, jnp.asarray(video[0]))
    maps = []
    for k in range(1, 6):
        sub = jnp.stack([jnp.asarray(video[k - 1]), jnp.asarray(video[k])])  # the step's frames end at t_k
        m, carry = step(carry, sub, jnp.arange(2, dtype=jnp.int32))
        maps.append(m)
    win = causal_windows(jnp.asarray(video), 4)[5]
    np.testing.assert_allclose(np.asarray(maps[-1]), np.asarray(predict(tiny_model, win[None])["prei"][0]),
                               atol=1e-5)
    # frozen: changing the model afterwards does not change the source
    from flax import nnx

    other = new_simulator(tiny_cfg)
    src2 = make_event_source("learned_ts", model=other)
    before = np.asarray(src2.predict(win))
    nnx.update(other, jax.tree.map(jnp.zeros_like, nnx.state(other, nnx.Param)))
    np.testing.assert_array_equal(before, np.asarray(src2.predict(win)))
    assert not np.array_equal(before, np.asarray(predict(other, win[None])["ts"][0]))
    with pytest.raises(ValueError, match="unknown event source"):
        make_event_source("v2e")
    with pytest.raises(ValueError, match="needs model"):
        make_event_source("learned_ts")
    with pytest.raises(ValueError, match="takes no model"):
        make_event_source("dvs_prei", model=tiny_model)


def test_event_source_dvs_matches_dvs_prei():
    from eventvla_jax.events import PREIConfig, dvs_prei, init_sensor

    rng = np.random.default_rng(4)
    frames = rng.uniform(0.2, 0.8, (6, 16, 16, 3)).astype(np.float32)
    cfg = DVSConfig(capacity=4096)
    src = make_event_source("dvs_prei", dvs_cfg=cfg)
    key = jax.random.key(0)
    c = src.init(key, jnp.asarray(frames[0]), 0)
    ts = jnp.asarray([1000, 2000, 3000, 4000, 5000], jnp.int32)
    m, _ = src.step(c, jnp.asarray(frames[1:]), ts)
    ref, _ = dvs_prei(frames[1:], ts, cfg=cfg, prei_cfg=PREIConfig(), state=init_sensor(key, frames[0], 0, cfg))
    np.testing.assert_array_equal(np.asarray(m), np.asarray(ref))
    assert float(jnp.max(m)) > 0


def test_targets_are_causal(tiny_cfg):
    """The emulator targets at control step k do not change when the DVS-rate frames after t_k change."""
    cfg = tiny_cfg.data
    src = synthetic_source(cfg.height, cfg.width, cfg.seed)
    frames = np.asarray(src(0, cfg.hi_times_s()))
    k = 5
    cut = k * cfg.frames_per_step + 1
    alt = frames.copy()
    alt[cut:] = np.random.default_rng(5).uniform(0, 1, alt[cut:].shape).astype(np.float32)
    key = jax.random.key(7)
    a = emulate_targets(frames, cfg.hi_times_us(), key, cfg)
    b = emulate_targets(alt, cfg.hi_times_us(), key, cfg)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(np.asarray(x[:k + 1]), np.asarray(y[:k + 1]))
        assert not np.array_equal(np.asarray(x[k + 1:]), np.asarray(y[k + 1:]))
    rgb, prei, ts, nd = a
    assert int(nd) == 0
    np.testing.assert_array_equal(np.asarray(rgb), frames[::cfg.frames_per_step])
    assert float(jnp.max(prei[0])) == 0.0 and float(jnp.max(prei[1:])) > 0.5 and float(jnp.max(ts[1:])) > 0.5


def test_dataset_split_and_batches(tiny_cfg, train_data):
    cfg = tiny_cfg.data
    tr, held = split_ids(cfg)
    assert set(tr).isdisjoint(held) and len(tr) == cfg.n_train and len(held) == cfg.n_heldout
    assert tuple(np.asarray(train_data.traj_ids)) == tr
    assert train_data.rgb.shape == (cfg.n_train, cfg.steps, 32, 32, 3)
    b = sample_batch(train_data, jax.random.key(0), 5, cfg.history, cfg.t_min)
    assert b["frames"].shape == (5, 4, 32, 32, 3) and b["prei"].shape == (5, 32, 32, 3)
    assert b["ts"].shape == (5, 32, 32, 2) and set(b) == {"frames", "prei", "ts"}
    # different scenes per trajectory
    assert not np.allclose(np.asarray(train_data.rgb[0, 0]), np.asarray(train_data.rgb[1, 0]))


def test_data_config_validation():
    with pytest.raises(ValueError, match=">= 500"):
        DataConfig(event_hz=100.0)
    with pytest.raises(ValueError, match="whole multiple"):
        DataConfig(event_hz=510.0)
    with pytest.raises(ValueError, match="steps"):
        DataConfig(steps=4, history=4)
    with pytest.raises(ValueError, match="first_step"):
        DataConfig(steps=6, first_step=0)
    cfg = DataConfig(height=16, width=16, steps=6)
    with pytest.raises(ValueError, match="frames_hi must have shape"):
        emulate_targets(np.zeros((3, 16, 16, 3), np.float32), np.arange(3), jax.random.key(0), cfg)
    assert DataConfig.from_dict(dataclasses.asdict(cfg)) == cfg


def test_event_source_learned_vmaps_over_envs(tiny_model):
    """A batch of envs (``jax.vmap`` of init / step, as the env's step_batch does) gives the
    per-env results."""
    src = make_event_source("learned_ts", model=tiny_model)
    rng = np.random.default_rng(6)
    first = jnp.asarray(rng.uniform(0, 1, (2, 32, 32, 3)).astype(np.float32))
    sub = jnp.asarray(rng.uniform(0, 1, (2, 3, 32, 32, 3)).astype(np.float32))
    ts = jnp.arange(3, dtype=jnp.int32)
    carry = jax.vmap(lambda f: src.init(None, f))(first)
    maps, carry = jax.jit(jax.vmap(lambda c, f: src.step(c, f, ts)))(carry, sub)
    assert maps.shape == (2, 32, 32, 2) and carry.shape == (2, 4, 32, 32, 3)
    for i in range(2):
        win = jnp.concatenate([jnp.broadcast_to(first[i], (3, 32, 32, 3)), sub[i, -1:]], 0)
        np.testing.assert_allclose(np.asarray(maps[i]), np.asarray(src.predict(win)), atol=1e-5)
