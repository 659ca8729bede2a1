"""The jitted train step: values against a float64 NumPy AdamW reference, frozen params,
non-finite steps, validation, bf16 compute, and (in a subprocess with 4 CPU devices) the
data-parallel step against the single-device step."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.train.optim import TrainConfig, lr_schedule, make_optimizer
from eventvla_jax.train.step import (init_train_state, make_mesh, make_train_step, merge_model,
                                     shard_batch)

from .standin import DOUT, RANK, TRAINABLE, StandIn, loss_fn, make_batch

CFG = TrainConfig(lr=3e-2, weight_decay=0.05, decay_step=2, decay_factor=0.1, clip_norm=0.5, batch_size=8)
TX = make_optimizer(CFG)
MESH = make_mesh()


@pytest.fixture(scope="module")
def step_fn():
    graphdef, _ = init_train_state(StandIn(nnx.Rngs(0)), TX, TRAINABLE, jax.random.key(0), MESH)
    return graphdef, make_train_step(graphdef, loss_fn, TX, TRAINABLE, MESH, lr_fn=lr_schedule(CFG))


def _np_tree(state):
    def host(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.array(x)

    return jax.tree.map(host, state)


# ------------------------------------------------------------------------------------------
# float64 NumPy reference: forward, hand-written backward, clip + AdamW
# ------------------------------------------------------------------------------------------

def _ref_loss_and_grads(p, frozen, x, y, step):
    w1, b1 = frozen["w1"], frozen["b1"]
    h = np.tanh(x @ w1 + b1)
    pred = h @ p["w2"] + p["b2"] + h @ p["a"] @ p["b"]
    n = pred.size
    mse = np.mean((pred - y) ** 2)
    rw = 1e-3 * min(step / 10.0, 1.0)
    reg = rw * np.mean(p["b"] ** 2)
    dpred = 2.0 * (pred - y) / n
    grads = {
        "w2": h.T @ dpred,
        "b2": dpred.sum(0),
        "a": h.T @ (dpred @ p["b"].T),
        "b": (h @ p["a"]).T @ dpred + rw * 2.0 * p["b"] / (RANK * DOUT),
    }
    return mse + reg, grads


def _ref_run(p, frozen, batches, cfg):
    p = {k: v.astype(np.float64) for k, v in p.items()}
    mu = {k: np.zeros_like(v) for k, v in p.items()}
    nu = {k: np.zeros_like(v) for k, v in p.items()}
    losses, norms = [], []
    for t, (x, y) in enumerate(batches):
        loss, g = _ref_loss_and_grads(p, frozen, x, y, t)
        gn = np.sqrt(sum(np.sum(v ** 2) for v in g.values()))
        scale = min(1.0, cfg.clip_norm / gn)
        g = {k: v * scale for k, v in g.items()}
        lr = cfg.lr * (cfg.decay_factor if t >= cfg.decay_step else 1.0)
        for k in p:
            mu[k] = cfg.b1 * mu[k] + (1 - cfg.b1) * g[k]
            nu[k] = cfg.b2 * nu[k] + (1 - cfg.b2) * g[k] ** 2
            mhat = mu[k] / (1 - cfg.b1 ** (t + 1))
            vhat = nu[k] / (1 - cfg.b2 ** (t + 1))
            p[k] = p[k] - lr * (mhat / (np.sqrt(vhat) + cfg.eps) + cfg.weight_decay * p[k])
        losses.append(loss)
        norms.append(gn)
    return p, losses, norms


def test_step_matches_float64_adamw_reference(step_fn):
    graphdef, step = step_fn
    model = StandIn(nnx.Rngs(0))
    _, state = init_train_state(model, TX, TRAINABLE, jax.random.key(0), MESH)
    p0 = {"w2": np.asarray(model.l2.kernel[...], np.float64), "b2": np.asarray(model.l2.bias[...], np.float64),
          "a": np.asarray(model.lora_a[...], np.float64), "b": np.asarray(model.lora_b[...], np.float64)}
    frozen = {"w1": np.asarray(model.l1.kernel[...], np.float64), "b1": np.asarray(model.l1.bias[...], np.float64)}
    batches = [make_batch(jax.random.key(10 + t)) for t in range(4)]
    losses, norms, lrs = [], [], []
    for b in batches:
        state, m = step(state, shard_batch(b, MESH))
        m = jax.device_get(m)
        assert bool(m["finite"])
        losses.append(float(m["loss"]))
        norms.append(float(m["grad_norm"]))
        lrs.append(float(m["lr"]))
    ref_p, ref_losses, ref_norms = _ref_run(p0, frozen, [(np.asarray(b["x"], np.float64), np.asarray(b["y"], np.float64))
                                                         for b in batches], CFG)
    np.testing.assert_allclose(losses, ref_losses, rtol=2e-5)
    np.testing.assert_allclose(norms, ref_norms, rtol=2e-5)
    np.testing.assert_allclose(lrs, [3e-2, 3e-2, 3e-3, 3e-3], rtol=1e-6)
    out = merge_model(graphdef, state)
    np.testing.assert_allclose(np.asarray(out.l2.kernel[...]), ref_p["w2"], atol=2e-6)
    np.testing.assert_allclose(np.asarray(out.l2.bias[...]), ref_p["b2"], atol=2e-6)
    np.testing.assert_allclose(np.asarray(out.lora_a[...]), ref_p["a"], atol=2e-6)
    np.testing.assert_allclose(np.asarray(out.lora_b[...]), ref_p["b"], atol=2e-6)
    assert int(state.step) == 4


def test_frozen_params_bit_identical_and_buffers_updated(step_fn):
    _, step = step_fn
    model = StandIn(nnx.Rngs(3))
    w1, b1 = np.array(model.l1.kernel[...]), np.array(model.l1.bias[...])
    w2 = np.array(model.l2.kernel[...])
    _, state = init_train_state(model, TX, TRAINABLE, jax.random.key(0), MESH)
    for t in range(3):
        state, _ = step(state, shard_batch(make_batch(jax.random.key(t)), MESH))
    assert np.array_equal(np.asarray(state.rest["l1"]["kernel"][...]), w1)
    assert np.array_equal(np.asarray(state.rest["l1"]["bias"][...]), b1)
    assert not np.array_equal(np.asarray(state.params["l2"]["kernel"][...]), w2)
    assert int(state.rest["calls"][...]) == 3  # the forward pass's buffer update is carried
    # the input model was not invalidated by donation and is unchanged
    assert np.array_equal(np.asarray(model.l2.kernel[...]), w2)
    assert jax.tree.all(jax.tree.map(lambda x: x.dtype == jnp.float32, state.opt_state[1][0].mu))


def test_nonfinite_step_returns_input_state(step_fn):
    _, step = step_fn
    _, state = init_train_state(StandIn(nnx.Rngs(0)), TX, TRAINABLE, jax.random.key(0), MESH)
    state, _ = step(state, shard_batch(make_batch(jax.random.key(0)), MESH))
    before = _np_tree(state)
    bad = make_batch(jax.random.key(1))
    bad = {"x": bad["x"].at[0, 0].set(jnp.nan), "y": bad["y"]}
    state, m = step(state, shard_batch(bad, MESH))
    assert not bool(m["finite"]) and not np.isfinite(float(m["loss"]))
    after = _np_tree(state)
    for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(after)):
        assert np.array_equal(a, b)
    assert int(state.step) == 1


def test_with_key_passes_per_step_keys():
    seen = []

    def keyed_loss(model, batch, step, key):
        noise = jax.random.normal(key, ())
        loss, m = loss_fn(model, batch, step)
        return loss, dict(m, noise=noise)

    graphdef, state = init_train_state(StandIn(nnx.Rngs(0)), TX, TRAINABLE, jax.random.key(7), MESH)
    step = make_train_step(graphdef, keyed_loss, TX, TRAINABLE, MESH, with_key=True)
    b = shard_batch(make_batch(jax.random.key(0)), MESH)
    for _ in range(2):
        state, m = step(state, b)
        seen.append(float(m["noise"]))
    expect = [float(jax.random.normal(jax.random.fold_in(jax.random.key(7), s), ())) for s in range(2)]
    np.testing.assert_allclose(seen, expect, rtol=1e-6)


def test_bf16_compute_keeps_float32_master_weights():
    class BF(nnx.Module):
        def __init__(self, rngs):
            self.l = nnx.Linear(4, 2, dtype=jnp.bfloat16, param_dtype=jnp.float32, rngs=rngs)

    def bf_loss(model, batch, step):
        pred = model.l(batch["x"])
        assert pred.dtype == jnp.bfloat16
        loss = jnp.mean((pred.astype(jnp.float32) - batch["y"]) ** 2)
        return loss, {}

    graphdef, state = init_train_state(BF(nnx.Rngs(0)), TX, nnx.Param, jax.random.key(0), MESH)
    step = make_train_step(graphdef, bf_loss, TX, nnx.Param, MESH)
    state, m = step(state, shard_batch(make_batch(jax.random.key(0)), MESH))
    assert bool(m["finite"])
    for leaf in jax.tree.leaves((state.params, state.opt_state)):
        assert leaf.dtype in (jnp.float32, jnp.int32), leaf.dtype


def test_validation_errors():
    with pytest.raises(ValueError, match="selects no parameters"):
        init_train_state(StandIn(nnx.Rngs(0)), TX, nnx.PathContains("nope"), jax.random.key(0), MESH)

    class Half(nnx.Module):
        def __init__(self, rngs):
            self.l = nnx.Linear(4, 2, param_dtype=jnp.bfloat16, rngs=rngs)

    with pytest.raises(ValueError, match="master weights must be float32"):
        init_train_state(Half(nnx.Rngs(0)), TX, nnx.Param, jax.random.key(0), MESH)
    with pytest.raises(ValueError, match="scalar"):
        shard_batch({"x": jnp.ones((4, 2)), "t": jnp.float32(1.0)}, MESH)
    with pytest.raises(ValueError, match="disagree"):
        shard_batch({"x": jnp.ones((4, 2)), "y": jnp.ones((6, 2))}, MESH)
    with pytest.raises(ValueError, match="at least one device"):
        make_mesh([])

    def vector_loss(model, batch, step):
        return jnp.ones(3), {}

    graphdef, state = init_train_state(StandIn(nnx.Rngs(0)), TX, TRAINABLE, jax.random.key(0), MESH)
    with pytest.raises(ValueError, match="scalar loss"):
        make_train_step(graphdef, vector_loss, TX, TRAINABLE, MESH)(state, shard_batch(make_batch(jax.random.key(0)),
                                                                                       MESH))


def test_train_config_and_schedule():
    with pytest.raises(ValueError, match="lr"):
        TrainConfig(lr=0.0)
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="b2"):
        TrainConfig(b2=1.0)
    with pytest.raises(ValueError, match="unknown TrainConfig fields"):
        TrainConfig().replace(learning_rate=1.0)
    cfg = TrainConfig(lr=1e-3, warmup_steps=4, decay_step=10, decay_factor=0.1)
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg
    sched = lr_schedule(cfg)
    got = [float(sched(s)) for s in (0, 1, 3, 9, 10, 50)]
    np.testing.assert_allclose(got, [2.5e-4, 5e-4, 1e-3, 1e-3, 1e-4, 1e-4], rtol=1e-6)
    assert TrainConfig().lr == 5e-5 and TrainConfig().weight_decay == 0.01 and TrainConfig().decay_step == 50_000
    assert TrainConfig().batch_size == 64


def test_sharded_step_equals_single_device_step():
    """4 fake CPU devices (XLA_FLAGS must be set before jax is imported: a subprocess)."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.run([sys.executable, "-m", "tests.train.sharded_check"], cwd=root, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["n_devices"] == 4
    assert res["batch_shards"] == 4 and res["params_replicated"]
    assert res["max_loss_diff"] < 1e-6, res
    assert res["max_param_diff"] < 1e-6, res
    assert "not divisible" in res["indivisible_error"]
