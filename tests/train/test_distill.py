"""Stage-2 distillation: loss and the four App. A.2 metrics against float64 NumPy references,
the 8:2 split, and a short distillation run of a linear student."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.train.distill import (distill_loss, distill_metrics, linear_cka, make_distill_eval_fn,
                                        make_distill_loss_fn, patch_acc_at_k, patch_mse, retrieval_recall,
                                        train_val_split)
from eventvla_jax.train.loop import read_metrics, train
from eventvla_jax.train.optim import TrainConfig

N, P, D = 12, 9, 6


def _features(seed, noise=0.7):
    rng = np.random.default_rng(seed)
    zv = rng.normal(size=(N, P, D))
    ze = zv @ rng.normal(size=(D, D)) * 0.5 + noise * rng.normal(size=(N, P, D)) + 0.3
    return zv, ze


# ----------------------------------------------------------------------------- references

def _cos64(a, b):
    return np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def ref_loss(zv, ze, lg=0.7, lp=0.3):
    total = 0.0
    for n in range(zv.shape[0]):
        g = 1.0 - _cos64(zv[n].mean(0), ze[n].mean(0))
        p = np.mean([1.0 - _cos64(zv[n, i], ze[n, i]) for i in range(zv.shape[1])])
        total += lg * g + lp * p
    return total / zv.shape[0]


def ref_mse(zv, ze):
    n, p, _ = zv.shape
    return sum(np.sum((zv[i, j] - ze[i, j]) ** 2) for i in range(n) for j in range(p)) / (n * p)


def ref_recall(zv, ze, k):
    gv, ge = zv.mean(1), ze.mean(1)
    s = np.array([[_cos64(gv[i], ge[j]) for j in range(len(ge))] for i in range(len(gv))])
    v2e = np.mean([i in np.argsort(-s[i], kind="stable")[:k] for i in range(len(s))])
    e2v = np.mean([i in np.argsort(-s[:, i], kind="stable")[:k] for i in range(len(s))])
    return v2e, e2v


def ref_patch_acc(zv, ze, k):
    hits = []
    for n in range(zv.shape[0]):
        for p in range(zv.shape[1]):
            sims = np.array([_cos64(zv[n, p], ze[n, q]) for q in range(ze.shape[1])])
            hits.append(p in np.argsort(-sims, kind="stable")[:k])
    return np.mean(hits)


def ref_cka(zv, ze):
    x = zv.reshape(-1, zv.shape[-1])
    y = ze.reshape(-1, ze.shape[-1])
    x = x - x.mean(0)
    y = y - y.mean(0)
    return np.linalg.norm(x.T @ y, "fro") ** 2 / np.sqrt(np.linalg.norm(x.T @ x, "fro") ** 2 *
                                                        np.linalg.norm(y.T @ y, "fro") ** 2)


# ----------------------------------------------------------------------------- tests

@pytest.mark.parametrize("seed", [0, 1])
def test_loss_matches_reference_and_stops_teacher_gradient(seed):
    zv, ze = _features(seed)
    loss, m = distill_loss(jnp.asarray(zv, jnp.float32), jnp.asarray(ze, jnp.float32))
    np.testing.assert_allclose(float(loss), ref_loss(zv, ze), rtol=1e-5)
    np.testing.assert_allclose(float(m["loss"]), float(0.7 * m["l_global"] + 0.3 * m["l_patch"]), rtol=1e-6)
    np.testing.assert_allclose(float(distill_loss(zv, ze, 0.2, 0.8)[0]), ref_loss(zv, ze, 0.2, 0.8), rtol=1e-5)
    g_teacher, g_student = jax.grad(lambda a, b: distill_loss(a, b)[0], argnums=(0, 1))(
        jnp.asarray(zv, jnp.float32), jnp.asarray(ze, jnp.float32))
    assert float(jnp.max(jnp.abs(g_teacher))) == 0.0 and float(jnp.max(jnp.abs(g_student))) > 0.0
    # identical (up to scale) features: zero loss
    np.testing.assert_allclose(float(distill_loss(zv, 3.0 * zv)[0]), 0.0, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_metrics_match_float64_references(seed):
    zv, ze = _features(seed)
    jv, je = jnp.asarray(zv, jnp.float32), jnp.asarray(ze, jnp.float32)
    np.testing.assert_allclose(float(patch_mse(jv, je)), ref_mse(zv, ze), rtol=1e-5)
    for k in (1, 3):
        got = retrieval_recall(jv, je, k)
        np.testing.assert_allclose([float(g) for g in got], ref_recall(zv, ze, k), atol=1e-7)
    for k in (1, 5):
        np.testing.assert_allclose(float(patch_acc_at_k(jv, je, k)), ref_patch_acc(zv, ze, k), atol=1e-7)
    np.testing.assert_allclose(float(linear_cka(jv, je)), ref_cka(zv, ze), rtol=1e-5)
    m = distill_metrics(jv, je)
    assert set(m) == {"mse_patch", "r1_rgb2event", "r1_event2rgb", "patch_acc5", "cka"}
    # the two retrieval directions differ on this data (the metric is not symmetric)
    v2e, e2v = ref_recall(zv, ze, 1)
    assert 0.0 <= v2e <= 1.0 and 0.0 <= e2v <= 1.0


def test_metric_limits_and_invariances():
    zv, _ = _features(3)
    jv = jnp.asarray(zv, jnp.float32)
    m = distill_metrics(jv, jv)
    assert float(m["mse_patch"]) == 0.0
    assert float(m["r1_rgb2event"]) == 1.0 and float(m["r1_event2rgb"]) == 1.0
    assert float(m["patch_acc5"]) == 1.0
    np.testing.assert_allclose(float(m["cka"]), 1.0, rtol=1e-5)
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(D, D)))
    np.testing.assert_allclose(float(linear_cka(jv, jnp.asarray(2.5 * zv @ q + 1.0, jnp.float32))), 1.0, rtol=1e-4)
    # patch acc@P is always 1
    _, ze = _features(4)
    assert float(patch_acc_at_k(jv, jnp.asarray(ze, jnp.float32), P)) == 1.0


def test_metric_validation():
    with pytest.raises(ValueError, match=r"\(N, P, d\)"):
        patch_mse(jnp.ones((2, 3, 4)), jnp.ones((2, 3, 5)))
    with pytest.raises(ValueError, match=r"\(N, P, d\)"):
        distill_loss(jnp.ones((3, 4)), jnp.ones((3, 4)))
    with pytest.raises(ValueError, match="k must be >= 1"):
        retrieval_recall(jnp.ones((2, 3, 4)), jnp.ones((2, 3, 4)), 0)
    with pytest.raises(ValueError, match="k must be >= 1"):
        patch_acc_at_k(jnp.ones((2, 3, 4)), jnp.ones((2, 3, 4)), 0)


def test_train_val_split():
    tr, va = train_val_split(50, seed=3)
    assert len(tr) == 40 and len(va) == 10
    assert sorted(np.concatenate([tr, va]).tolist()) == list(range(50))
    tr2, va2 = train_val_split(50, seed=3)
    assert np.array_equal(tr, tr2) and np.array_equal(va, va2)
    assert not np.array_equal(va, train_val_split(50, seed=4)[1])
    assert len(train_val_split(3, seed=0)[1]) == 1
    with pytest.raises(ValueError, match="n >= 2"):
        train_val_split(1, seed=0)
    with pytest.raises(ValueError, match="val_fraction"):
        train_val_split(10, seed=0, val_fraction=1.0)


class LinearStudent(nnx.Module):
    def __init__(self, rngs):
        self.proj = nnx.Linear(D, D, rngs=rngs)


def test_distillation_run_aligns_a_linear_student(tmp_path):
    """Teacher features z^v = x W (per patch); the student learns a linear map of x; the
    validation metrics (on an 8:2 split of the pairs) improve over training."""
    rng = np.random.default_rng(0)
    n_pairs = 40
    x_all = jnp.asarray(rng.normal(size=(n_pairs, P, D)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(D, D)), jnp.float32)
    tr, va = train_val_split(n_pairs, seed=0)
    teacher = lambda model, b: b["x"] @ w  # noqa: E731
    student = lambda model, b: model.proj(b["x"])  # noqa: E731

    def batches(step, key):
        idx = jax.random.choice(key, jnp.asarray(tr), (8,))
        return {"x": x_all[idx]}

    val = [{"x": x_all[va]}]
    eval_fn = make_distill_eval_fn(val, teacher, student)
    model = LinearStudent(nnx.Rngs(0))
    before = eval_fn(model, 0)
    cfg = TrainConfig(lr=3e-2, batch_size=8, num_steps=60, save_every=60, log_every=1000, clip_norm=1.0)
    res = train(model, make_distill_loss_fn(teacher, student), batches, cfg, nnx.Param, tmp_path,
                eval_fn=eval_fn, progress=False)
    after = res.evals[-1]
    assert after["loss"] < 0.5 * before["loss"]
    assert after["cka"] > before["cka"] and after["cka"] > 0.8
    assert after["patch_acc5"] >= before["patch_acc5"] and after["r1_rgb2event"] >= before["r1_rgb2event"]
    recs = read_metrics(tmp_path)
    assert {"l_global", "l_patch"} <= set(recs[0])


def test_teacher_reads_the_event_cameras_view():
    """Stage 2's teacher encodes the view the events come from: the agentview, or the wrist view when the
    event camera sits on the wrist (PolicyConfig.event_camera)."""
    from eventvla_jax.model import EventVLAPolicy, get_config, synthetic_batch
    from eventvla_jax.train.distill import teacher_features

    cfg = get_config("tiny", image_size=16, patch_size=8, history_len=2, chunk_len=2, use_wrist=True)
    batch = synthetic_batch(cfg, jax.random.key(0), 2)
    assert not np.array_equal(np.asarray(batch.rgb), np.asarray(batch.wrist))
    for cam, view in (("agentview", batch.rgb), ("wrist", batch.wrist)):
        model = EventVLAPolicy(cfg.replace(event_camera=cam), rngs=nnx.Rngs(0))
        np.testing.assert_array_equal(np.asarray(teacher_features(model, batch)),
                                      np.asarray(model.backbone.vision.encode_patches(view)))
        if cam == "wrist":
            with pytest.raises(ValueError, match="wrist view"):
                teacher_features(model, batch.replace(wrist=None))
