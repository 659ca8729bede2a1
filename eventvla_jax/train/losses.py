"""Training objective of Event-VLA (Sec. 3.4, App. A.4): Eq. 9-12.

Conventions (the paper leaves these open; chosen here and used everywhere):

* :func:`action_loss` (Eq. 9): ``||a_hat - a||_1`` **summed over the 7 action dims**, then
  averaged over the K chunk steps and over the batch.
* :func:`content_mask`: ``M (B, K, H, W)`` in {0, 1} is 1 where the target PREI ``E_{t+k}`` *or* the
  current PREI (last frame of the event history) is non-zero in any channel, dilated by
  ``dilate_px`` pixels with a ``(2 d + 1)^2`` max-pool (stride 1, SAME).  The union with the
  current frame keeps the loss on regions where activity *stops*; the dilation keeps a thin
  band of background around edges so the head also learns where events end.
* :func:`event_loss` (Eq. 10): per (b, k), ``sum_{h,w,c} M |E_hat - E| / (sum_{h,w} M + eps)``:
  M is an H x W map broadcast over the 3 channels, ``||M||_1`` counts **pixels, not channels**
  (so the loss is a per-pixel L1 summed over channels, like the action loss); mean over K and B.
* :func:`deriv_loss` (Eq. 11): forward differences ``d_x E = E[:, x+1] - E[:, x]`` and
  ``d_y E = E[y+1] - E[y]``; each term is masked by M cropped to the anchor pixel
  (``M[:, :W-1]`` for x, ``M[:H-1]`` for y) and normalised by its own ``||M||_1 + eps``; the
  loss is the x term plus the y term, averaged over K and B.
* :func:`aux_weights`: ``lambda * min(1, step / warmup_steps)`` (linear warm-up, 5k steps in
  the paper; ``warmup_steps = 0`` means no warm-up).
* ``aux="no_mask"`` uses ``M = 1``; ``aux="none"`` drops both auxiliary terms (reported as 0).
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from ..model.config import PolicyConfig
from ..model.policy import Batch, EventVLAPolicy, PolicyOutput

Array = jax.Array

METRIC_KEYS = ("loss", "l_act", "l_evt", "l_deriv", "w_evt", "w_deriv")


def action_loss(pred: Array, target: Array) -> Array:
    """Eq. 9.  ``pred, target (B, K, D)`` -> scalar: mean over B and K of ``sum_D |pred - target|``."""
    if pred.shape != target.shape or pred.ndim != 3:
        raise ValueError(f"action_loss: expected two (B, K, D) arrays of one shape, got {pred.shape}, {target.shape}")
    d = jnp.abs(pred.astype(jnp.float32) - target.astype(jnp.float32))
    return jnp.mean(jnp.sum(d, axis=-1))


def content_mask(target_prei: Array, current_prei: Optional[Array], dilate_px: int = 2,
                 threshold: float = 0.0) -> Array:
    """Content mask M ``(B, K, H, W)`` float32 in {0, 1}.

    target_prei ``(B, K, H, W, C)``; current_prei ``(B, H, W, C')`` (last event frame) or None.
    A pixel is content if any channel of the target, or of the current frame, is ``> threshold``;
    the map is then dilated by ``dilate_px`` pixels (max-pool of side ``2 dilate_px + 1``).
    """
    if target_prei.ndim != 5:
        raise ValueError(f"content_mask: target_prei must be (B, K, H, W, C), got {target_prei.shape}")
    if dilate_px < 0:
        raise ValueError(f"content_mask: dilate_px must be >= 0, got {dilate_px}")
    m = jnp.any(target_prei > threshold, axis=-1)
    if current_prei is not None:
        b, _, h, w, _ = target_prei.shape
        if current_prei.ndim != 4 or current_prei.shape[:3] != (b, h, w):
            raise ValueError(f"content_mask: current_prei must be (B={b}, H={h}, W={w}, C), got {current_prei.shape}")
        m = m | jnp.any(current_prei > threshold, axis=-1)[:, None]
    m = m.astype(jnp.float32)
    if dilate_px > 0:
        win = 2 * dilate_px + 1
        m = jax.lax.reduce_window(m, -jnp.inf, jax.lax.max, (1, 1, win, win), (1, 1, 1, 1), "SAME")
    return m


def _masked_l1(diff: Array, mask: Array, eps: float) -> Array:
    """``diff (B, K, H, W, C)``, ``mask (B, K, H, W)`` -> mean_{B,K} sum(M |diff|) / (sum M + eps)."""
    num = jnp.sum(jnp.abs(diff) * mask[..., None], axis=(-3, -2, -1))
    den = jnp.sum(mask, axis=(-2, -1)) + eps
    return jnp.mean(num / den)


def _check_maps(name, pred, target, mask):
    if pred.shape != target.shape or pred.ndim != 5:
        raise ValueError(f"{name}: pred and target must be (B, K, H, W, C) of one shape, got {pred.shape}, {target.shape}")
    if mask.shape != pred.shape[:4]:
        raise ValueError(f"{name}: mask must be (B, K, H, W) = {pred.shape[:4]}, got {mask.shape}")


def event_loss(pred: Array, target: Array, mask: Array, eps: float = 1e-6) -> Array:
    """Eq. 10.  pred, target ``(B, K, H, W, C)``; mask ``(B, K, H, W)`` -> scalar (see module doc)."""
    _check_maps("event_loss", pred, target, mask)
    diff = pred.astype(jnp.float32) - target.astype(jnp.float32)
    return _masked_l1(diff, mask.astype(jnp.float32), eps)


def deriv_loss(pred: Array, target: Array, mask: Array, eps: float = 1e-6) -> Array:
    """Eq. 11.  Forward-difference gradients in x (W) and y (H); x term + y term (see module doc)."""
    _check_maps("deriv_loss", pred, target, mask)
    d = pred.astype(jnp.float32) - target.astype(jnp.float32)  # the difference operator is linear
    m = mask.astype(jnp.float32)
    dx = d[:, :, :, 1:] - d[:, :, :, :-1]
    dy = d[:, :, 1:] - d[:, :, :-1]
    return _masked_l1(dx, m[:, :, :, :-1], eps) + _masked_l1(dy, m[:, :, :-1], eps)


def aux_weights(step, warmup_steps: int, lambda_evt: float = 0.1, lambda_deriv: float = 0.3) -> tuple[Array, Array]:
    """Linear warm-up of the auxiliary weights: ``lambda * clip(step / warmup_steps, 0, 1)``.

    ``step`` may be a traced integer; returns two float32 scalars ``(w_evt, w_deriv)``.
    """
    if warmup_steps < 0:
        raise ValueError(f"aux_weights: warmup_steps must be >= 0, got {warmup_steps}")
    if warmup_steps == 0:
        frac = jnp.float32(1.0)
    else:
        frac = jnp.clip(jnp.asarray(step, jnp.float32) / jnp.float32(warmup_steps), 0.0, 1.0)
    return jnp.float32(lambda_evt) * frac, jnp.float32(lambda_deriv) * frac


def total_loss(model_out: PolicyOutput, batch: Batch, step, cfg: PolicyConfig) -> tuple[Array, dict[str, Array]]:
    """Eq. 12: ``L = L_act + w_evt L_evt + w_deriv L_deriv`` -> ``(loss, metrics)``.

    metrics: float32 scalars ``loss, l_act, l_evt, l_deriv, w_evt, w_deriv`` (the auxiliary entries
    are 0 when ``cfg.aux == "none"``).  The mask follows ``cfg.aux`` (``no_mask``: M = 1) and uses
    ``batch.events[:, -1]`` as the current frame when events are given.
    """
    if batch.actions is None:
        raise ValueError("total_loss: batch.actions is None (the action chunk target is required)")
    l_act = action_loss(model_out.actions, batch.actions)
    zero = jnp.float32(0.0)
    if cfg.aux == "none":
        l_evt = l_deriv = w_evt = w_deriv = zero
    else:
        if model_out.future_prei is None:
            raise ValueError(f"total_loss: cfg.aux={cfg.aux!r} but the model produced no future_prei")
        if batch.future_prei is None:
            raise ValueError(f"total_loss: cfg.aux={cfg.aux!r} needs batch.future_prei, got None")
        target = batch.future_prei
        if cfg.aux == "no_mask":
            mask = jnp.ones(target.shape[:4], jnp.float32)
        else:
            current = None if batch.events is None else batch.events[:, -1]
            mask = content_mask(target, current, cfg.mask_dilate_px)
        mask = jax.lax.stop_gradient(mask)
        l_evt = event_loss(model_out.future_prei, target, mask, cfg.loss_eps)
        l_deriv = deriv_loss(model_out.future_prei, target, mask, cfg.loss_eps)
        w_evt, w_deriv = aux_weights(step, cfg.aux_warmup_steps, cfg.lambda_evt, cfg.lambda_deriv)
    loss = l_act + w_evt * l_evt + w_deriv * l_deriv
    metrics = dict(loss=loss, l_act=l_act, l_evt=l_evt, l_deriv=l_deriv, w_evt=w_evt, w_deriv=w_deriv)
    return loss, metrics


def compute_loss(model: EventVLAPolicy, batch: Batch, step, cfg: PolicyConfig, key: Optional[Array] = None,
                 use_events: Optional[bool] = None,
                 event_keep: Optional[Array] = None) -> tuple[Array, dict[str, Array]]:
    """Run ``model`` on ``batch`` and return :func:`total_loss`.

    Intended use: ``nnx.value_and_grad(compute_loss, argnums=nnx.DiffState(0, trainable_filter(stage)),
    has_aux=True)(model, batch, step, cfg, key)``.  ``key`` (PRNG key or None) enables dropout
    (``deterministic = key is None``); ``use_events`` defaults to ``cfg.fusion != "none"`` (pass
    ``False`` to pretrain the RGB pathway of an event model); ``event_keep`` ((B,) bool or None): per-sample
    event-pathway dropout (:meth:`EventVLAPolicy.features`).
    """
    use_events = cfg.has_events if use_events is None else bool(use_events)
    out = model(batch, use_events=use_events, deterministic=key is None, key=key, event_keep=event_keep)
    return total_loss(out, batch, step, cfg)
