"""Training-time augmentation of policy batches (on device, inside the jitted train step).

Three switchable transforms, set per stage by :class:`~eventvla_jax.train.optim.TrainConfig`
(all off by default, so the paper's recipe is unchanged unless a config turns them on):

* ``shift_px`` -- random shifts (DrQ-style): each sample is padded by ``shift_px`` pixels
  (edge replication) and cropped back at an offset drawn uniformly from
  ``[-shift_px, shift_px]^2``.  The agentview RGB, the event history and the future-PREI target
  share one offset (the event camera sits beside the RGB camera, so their pixels stay aligned);
  the wrist view gets its own -- which the events share instead when the event camera is on the wrist
  (``events_view="wrist"``, ``PolicyConfig.event_camera``).
* ``low_light_prob`` -- with this probability per sample the agentview (and wrist) RGB is degraded
  by one LIBERO-Cross level drawn uniformly from LL-Mild / LL-Dark / LL-Severe
  (:func:`eventvla_jax.degrade.apply`, a fresh noise key per sample).  A documented deviation
  from the paper (which trains on clean RGB): it lets a policy learn how each modality behaves
  in the dark.  The event maps are untouched (the event camera is a separate sensor).
* ``event_dropout`` -- with this probability per sample the whole event history is set to zero
  (the future-PREI target is kept), so the policy cannot lean on the event stream alone.

and :func:`drop_images`, the stage loss's image dropout (``TrainConfig.image_dropout``): the RGB of a share of
the samples zeroed, so an event policy also learns to act from its events alone.

Every draw comes from the step key, so a resumed run sees the same augmented batches.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import degrade
from ..events.source import EVENT_CAMERAS

Array = jax.Array

DARK_LEVELS = tuple(n for n in degrade.LEVEL_NAMES if n != "clean")


def shift_images(x: Array, offsets: Array, pad: int) -> Array:
    """Shift every sample of ``x (B, ..., H, W, C)`` by its integer offset.

    offsets: ``(B, 2)`` int32 ``(dy, dx)`` in ``[-pad, pad]``; output pixel ``(y, x)`` of sample b is
    input pixel ``(clip(y + dy), clip(x + dx))`` (edge replication beyond the border).
    """
    if pad == 0:
        return x
    widths = [(0, 0)] * (x.ndim - 3) + [(pad, pad), (pad, pad), (0, 0)]
    h, w = x.shape[-3], x.shape[-2]

    def one(img, off):
        p = jnp.pad(img, widths[1:], mode="edge")
        start = [0] * (img.ndim - 3) + [pad + off[0], pad + off[1], 0]
        return jax.lax.dynamic_slice(p, start, img.shape[:-3] + (h, w, img.shape[-1]))

    return jax.vmap(one)(x, offsets)


def _offsets(key: Array, b: int, pad: int) -> Array:
    return jax.random.randint(key, (b, 2), -pad, pad + 1, dtype=jnp.int32)


def low_light_images(images: Array, key: Array, on: Array, which: Array) -> Array:
    """Degrade the samples with ``on`` by the level ``DARK_LEVELS[which]`` (per-sample keys)."""
    levels = degrade.stack_levels(DARK_LEVELS)
    keys = jax.random.split(key, images.shape[0])

    def one(img, k, i):
        lv = jax.tree.map(lambda a: a[i], levels)
        return degrade.apply(img, lv, k)

    dark = jax.vmap(one)(images, keys, which)
    return jnp.where(on.reshape((-1,) + (1,) * (images.ndim - 1)), dark, images)


def augment_batch(batch, key: Array, *, shift_px: int = 0, low_light_prob: float = 0.0,
                  event_dropout: float = 0.0, events_view: str = "agentview"):
    """The augmented :class:`~eventvla_jax.model.Batch` (module doc); identity when all are off.

    Traceable; ``shift_px``, ``low_light_prob`` and ``event_dropout`` are static Python numbers;
    ``events_view``: the camera the event maps share their shift with ("agentview" or "wrist").
    """
    if events_view not in EVENT_CAMERAS:
        raise ValueError(f"events_view must be 'agentview' or 'wrist', got {events_view!r}")
    if not shift_px and not low_light_prob and not event_dropout:
        return batch
    b = batch.rgb.shape[0]
    k_shift, k_wshift, _, k_lv, k_deg, k_wdeg, k_drop = jax.random.split(key, 7)
    rgb, wrist, events, future = batch.rgb, batch.wrist, batch.events, batch.future_prei
    if shift_px:
        off = _offsets(k_shift, b, shift_px)
        off_w = _offsets(k_wshift, b, shift_px)
        off_ev = off_w if events_view == "wrist" else off
        rgb = shift_images(rgb, off, shift_px)
        if events is not None:
            events = shift_images(events, off_ev, shift_px)
        if future is not None:
            future = shift_images(future, off_ev, shift_px)
        if wrist is not None:
            wrist = shift_images(wrist, off_w, shift_px)
    if low_light_prob:
        on = low_light_mask(key, b, low_light_prob)
        which = jax.random.randint(k_lv, (b,), 0, len(DARK_LEVELS))
        rgb = low_light_images(rgb, k_deg, on, which)
        if wrist is not None:
            wrist = low_light_images(wrist, k_wdeg, on, which)
    if event_dropout and events is not None:
        drop = jax.random.uniform(k_drop, (b,)) < event_dropout
        events = jnp.where(drop.reshape((-1,) + (1,) * (events.ndim - 1)), 0.0, events).astype(events.dtype)
    return batch.replace(rgb=rgb, wrist=wrist, events=events, future_prei=future)


def low_light_mask(key: Array, batch_size: int, low_light_prob: float) -> Array:
    """``(batch_size,) bool``: the samples :func:`augment_batch` degrades with the same ``key`` and
    ``low_light_prob`` (the same draw; all False at 0), e.g. to treat the dark samples apart in the loss."""
    if not low_light_prob:
        return jnp.zeros((batch_size,), bool)
    return jax.random.uniform(jax.random.split(key, 7)[2], (batch_size,)) < low_light_prob


def drop_images(batch, key: Array, prob: float):
    """``(batch, dropped (B,) bool)``: with probability ``prob`` per sample the agentview RGB and the wrist view
    (if any) set to zeros, the constant a blind policy's vision encoder sees (``PolicyConfig.blind``); the event
    history, proprio, language and targets untouched.  Traceable; ``prob`` a static Python number in [0, 1]."""
    if not isinstance(prob, (int, float)) or isinstance(prob, bool) or not 0.0 <= prob <= 1.0:
        raise ValueError(f"image dropout must be a probability in [0, 1], got {prob!r}")
    b = batch.rgb.shape[0]
    dropped = jax.random.uniform(key, (b,)) < prob

    def zero(x):
        return None if x is None else jnp.where(dropped.reshape((-1,) + (1,) * (x.ndim - 1)), 0, x).astype(x.dtype)

    return batch.replace(rgb=zero(batch.rgb), wrist=zero(batch.wrist)), dropped


__all__ = ["augment_batch", "drop_images", "low_light_mask", "shift_images", "low_light_images", "DARK_LEVELS"]
