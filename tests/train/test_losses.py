"""Losses (Eq. 9-12) against independent float64 NumPy references."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.model import Batch, PolicyOutput, get_config
from eventvla_jax.train import action_loss, aux_weights, content_mask, deriv_loss, event_loss, total_loss

RNG = np.random.default_rng(0)
B, K, H, W, C = 2, 3, 9, 11, 3

_action = jax.jit(action_loss)
_mask = jax.jit(content_mask, static_argnums=(2,))
_event = jax.jit(event_loss)
_deriv = jax.jit(deriv_loss)
_total = jax.jit(total_loss, static_argnums=(3,))


def _sparse(shape, p=0.1):
    return np.where(RNG.random(shape[:-1] + (1,)) < p, RNG.random(shape), 0.0).astype(np.float32)


# ---------------- float64 references (loops, written independently of the jnp code) ----------------

def ref_action(pred, target):
    b, k, _ = pred.shape
    tot = 0.0
    for i in range(b):
        for j in range(k):
            tot += sum(abs(float(pred[i, j, d]) - float(target[i, j, d])) for d in range(pred.shape[2]))
    return tot / (b * k)


def ref_mask(target, current, d):
    b, k, h, w, _ = target.shape
    base = np.zeros((b, k, h, w), bool)
    for i in range(b):
        for j in range(k):
            for y in range(h):
                for x in range(w):
                    base[i, j, y, x] = (target[i, j, y, x] != 0).any() or (current is not None and
                                                                         (current[i, y, x] != 0).any())
    out = np.zeros((b, k, h, w), np.float64)
    for i in range(b):
        for j in range(k):
            for y in range(h):
                for x in range(w):
                    y0, y1, x0, x1 = max(0, y - d), min(h, y + d + 1), max(0, x - d), min(w, x + d + 1)
                    out[i, j, y, x] = float(base[i, j, y0:y1, x0:x1].any())
    return out


def ref_event(pred, target, mask, eps):
    b, k = pred.shape[:2]
    tot = 0.0
    for i in range(b):
        for j in range(k):
            num = 0.0
            for c in range(pred.shape[-1]):
                num += np.sum(mask[i, j] * np.abs(pred[i, j, ..., c].astype(np.float64) - target[i, j, ..., c]))
            tot += num / (mask[i, j].sum() + eps)
    return tot / (b * k)


def ref_deriv(pred, target, mask, eps):
    p, t, m = pred.astype(np.float64), target.astype(np.float64), mask.astype(np.float64)
    b, k, h, w, c = p.shape
    tot = 0.0
    for i in range(b):
        for j in range(k):
            nx = dx = ny = dy = 0.0
            for y in range(h):
                for x in range(w):
                    for ch in range(c):
                        if x + 1 < w:
                            g = (p[i, j, y, x + 1, ch] - p[i, j, y, x, ch]) - (t[i, j, y, x + 1, ch] - t[i, j, y, x, ch])
                            nx += m[i, j, y, x] * abs(g)
                        if y + 1 < h:
                            g = (p[i, j, y + 1, x, ch] - p[i, j, y, x, ch]) - (t[i, j, y + 1, x, ch] - t[i, j, y, x, ch])
                            ny += m[i, j, y, x] * abs(g)
                    if x + 1 < w:
                        dx += m[i, j, y, x]
                    if y + 1 < h:
                        dy += m[i, j, y, x]
            tot += nx / (dx + eps) + ny / (dy + eps)
    return tot / (b * k)


# ------------------------------------------ tests ------------------------------------------

def test_action_loss_matches_reference():
    pred, target = RNG.uniform(-1, 1, (B, 8, 7)).astype(np.float32), RNG.uniform(-1, 1, (B, 8, 7)).astype(np.float32)
    assert float(_action(pred, target)) == pytest.approx(ref_action(pred, target), rel=1e-5)
    assert float(_action(target, target)) == 0.0
    with pytest.raises(ValueError, match="action_loss"):
        action_loss(jnp.zeros((2, 8, 7)), jnp.zeros((2, 8, 6)))


@pytest.mark.parametrize("dilate", [0, 1, 2])
def test_content_mask_matches_reference(dilate):
    target = _sparse((B, K, H, W, C), 0.05)
    current = _sparse((B, H, W, 2), 0.05)
    np.testing.assert_array_equal(np.asarray(_mask(target, current, dilate)), ref_mask(target, current, dilate))
    np.testing.assert_array_equal(np.asarray(_mask(target, None, dilate)), ref_mask(target, None, dilate))


def test_content_mask_single_pixel_dilates_to_square():
    t = np.zeros((1, 1, 9, 9, 3), np.float32)
    t[0, 0, 4, 4, 1] = 0.3
    m = np.asarray(content_mask(jnp.asarray(t), None, 2))
    assert m.sum() == 25 and m[0, 0, 2:7, 2:7].all()
    with pytest.raises(ValueError, match="current_prei"):
        content_mask(jnp.asarray(t), jnp.zeros((1, 8, 9, 3)))
    with pytest.raises(ValueError, match="dilate_px"):
        content_mask(jnp.asarray(t), None, -1)


def test_event_and_deriv_losses_match_reference():
    pred = RNG.random((B, K, H, W, C)).astype(np.float32)
    target = _sparse((B, K, H, W, C), 0.3)
    mask = (RNG.random((B, K, H, W)) < 0.4).astype(np.float32)
    mask[1, 2] = 0.0  # an empty mask: the eps keeps it finite, it contributes 0
    for eps in (1e-6, 0.5):
        assert float(_event(pred, target, mask, eps)) == pytest.approx(ref_event(pred, target, mask, eps), rel=1e-5)
        assert float(_deriv(pred, target, mask, eps)) == pytest.approx(ref_deriv(pred, target, mask, eps), rel=1e-5)
    # M counts pixels (not channels): a constant error e on every channel of a full mask gives C * e
    ones = np.ones((B, K, H, W), np.float32)
    assert float(_event(target + 0.25, target, ones, 1e-6)) == pytest.approx(C * 0.25, rel=1e-5)
    # a constant offset has zero derivative error
    assert float(_deriv(target + 0.25, target, ones, 1e-6)) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="mask"):
        event_loss(jnp.asarray(pred), jnp.asarray(target), jnp.ones((B, K, H)))
    with pytest.raises(ValueError, match="deriv_loss"):
        deriv_loss(jnp.asarray(pred), jnp.asarray(target[:, :2]), jnp.asarray(mask))


def test_aux_weights_linear_warmup():
    f = jax.jit(aux_weights, static_argnums=(1,))
    for step, frac in [(0, 0.0), (250, 0.25), (1000, 1.0), (5000, 1.0)]:
        w_evt, w_deriv = f(jnp.int32(step), 1000)
        assert float(w_evt) == pytest.approx(0.1 * frac) and float(w_deriv) == pytest.approx(0.3 * frac)
    assert [float(w) for w in aux_weights(0, 0, 0.5, 0.7)] == pytest.approx([0.5, 0.7])
    with pytest.raises(ValueError, match="warmup_steps"):
        aux_weights(0, -1)


@functools.lru_cache(maxsize=None)
def _fake(seed=1):
    rng = np.random.default_rng(seed)
    s, k = 16, 8
    out = PolicyOutput(actions=jnp.asarray(rng.uniform(-1, 1, (B, k, 7)), jnp.float32),
                       future_prei=jnp.asarray(rng.random((B, k, s, s, 3)), jnp.float32))
    ev = _sparse((B, 8, s, s, 3), 0.05)
    batch = Batch(rgb=jnp.zeros((B, s, s, 3)), proprio=jnp.zeros((B, 8)), tokens=jnp.ones((B, 4), jnp.int32),
                  token_mask=jnp.ones((B, 4), bool), events=jnp.asarray(ev),
                  actions=jnp.asarray(rng.uniform(-1, 1, (B, k, 7)), jnp.float32),
                  future_prei=jnp.asarray(_sparse((B, k, s, s, 3), 0.05)))
    return out, batch


@pytest.mark.parametrize("aux", ["full", "no_mask", "none"])
def test_total_loss_composes_terms(aux):
    cfg = get_config("tiny", image_size=16, aux=aux, aux_warmup_steps=100, mask_dilate_px=1)
    out, batch = _fake()
    loss, m = _total(out, batch, jnp.int32(40), cfg)
    p, t, a = (np.asarray(x) for x in (out.future_prei, batch.future_prei, batch.actions))
    l_act = ref_action(np.asarray(out.actions), a)
    assert float(m["l_act"]) == pytest.approx(l_act, rel=1e-5)
    if aux == "none":
        assert float(loss) == pytest.approx(l_act, rel=1e-5)
        assert all(float(m[k]) == 0.0 for k in ("l_evt", "l_deriv", "w_evt", "w_deriv"))
        return
    mask = (ref_mask(t, np.asarray(batch.events)[:, -1], 1) if aux == "full" else np.ones(t.shape[:4]))
    l_evt, l_deriv = ref_event(p, t, mask, cfg.loss_eps), ref_deriv(p, t, mask, cfg.loss_eps)
    assert float(m["l_evt"]) == pytest.approx(l_evt, rel=1e-5)
    assert float(m["l_deriv"]) == pytest.approx(l_deriv, rel=1e-5)
    assert float(m["w_evt"]) == pytest.approx(0.1 * 0.4) and float(m["w_deriv"]) == pytest.approx(0.3 * 0.4)
    assert float(loss) == pytest.approx(l_act + 0.04 * l_evt + 0.12 * l_deriv, rel=1e-5)
    assert float(m["loss"]) == pytest.approx(float(loss))


def test_total_loss_missing_targets_raise():
    cfg = get_config("tiny", image_size=16)
    out, batch = _fake()
    with pytest.raises(ValueError, match="future_prei"):
        total_loss(out, batch.replace(future_prei=None), 0, cfg)
    with pytest.raises(ValueError, match="no future_prei"):
        total_loss(out.replace(future_prei=None), batch, 0, cfg)
    with pytest.raises(ValueError, match="actions"):
        total_loss(out, batch.replace(actions=None), 0, cfg)
