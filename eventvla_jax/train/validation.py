"""Open-loop action error on held-out demo episodes: the policy stages' validation metric.

With ``ExperimentConfig.val_episodes = k > 0`` every stage trains on the demo anchors of all but the last
``k`` episodes of each task (:meth:`~eventvla_jax.data.DemoDataset.split_episodes`) and, every
``TrainConfig.eval_every`` steps and at the end, :func:`make_action_eval_fn` measures the policy on anchors
of the held-out episodes it never trained on (``metrics.jsonl`` rows of kind ``"eval"``):

* ``val_l_act``            -- the L1 action error of Eq. 9 (:func:`~.losses.action_loss`: mean over the
  chunk of the sum over the 7 action dims, in the policy's action units) on the recorded inputs, with the
  events the stage trains on (none in stage 1), no augmentation, deterministic forward pass;
* ``val_l_act_ll_severe``  -- the same anchors with the agentview (and wrist) RGB through the LL-Severe
  degradation (:mod:`eventvla_jax.degrade`, a fixed key per batch and a fresh noise key per sample), the
  events untouched: how much the dark costs the policy open loop (not for a blind policy);
* ``val_l_act_no_events``  -- an event policy's error with its event pathway off (the "w/o event"
  model, ``use_events=False``).

Open-loop error is a proxy: a policy can have a low error and still drift in closed loop, so the rollouts
stay the measure of success; the held-out error says whether a stage under- or over-fits the demos and
costs a few forward passes instead of a closed-loop evaluation.  At most ``max_anchors`` evenly spaced
held-out anchors are used (a whole number of batches, so one compiled function serves every call).
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from .augment import DARK_LEVELS, low_light_images
from .losses import action_loss

VAL_KEYS = ("val_l_act", "val_l_act_ll_severe", "val_l_act_no_events")


def pick_anchors(val_idx, max_anchors: int, batch_size: int) -> np.ndarray:
    """At most ``max_anchors`` evenly spaced entries of ``val_idx``, a multiple of ``batch_size`` of them
    (all of them, if fewer than one batch)."""
    val_idx = np.asarray(val_idx, np.int64).reshape(-1)
    if val_idx.size == 0:
        raise ValueError("no held-out anchors to validate on")
    if max_anchors < 1 or batch_size < 1:
        raise ValueError(f"max_anchors and batch_size must be >= 1, got {max_anchors}, {batch_size}")
    n = min(int(max_anchors), val_idx.size)
    if n >= batch_size:
        n -= n % batch_size
    pos = np.floor(np.arange(n) * (val_idx.size / n)).astype(np.int64)
    return val_idx[pos]


def make_action_eval_fn(data, val_idx, *, use_events: bool, batch_size: int, max_anchors: int = 512,
                        seed: int = 0) -> Callable[[nnx.Module, int], dict]:
    """``eval_fn(model, step) -> {name: float}`` for :func:`~.loop.train` (module doc).

    data: the stage's :class:`~eventvla_jax.data.DemoDataset`; val_idx: its held-out anchor indices;
    use_events: whether the stage feeds the event history (False in stage 1); seed: the degradation keys.
    """
    idx = pick_anchors(val_idx, max_anchors, batch_size)
    bs = min(int(batch_size), idx.size)
    chunks = [idx[i:i + bs] for i in range(0, idx.size, bs)]
    severe = DARK_LEVELS.index("ll_severe")
    cache: dict = {}

    def compiled(graphdef, cfg):
        if "fn" in cache:
            return cache["fn"]

        @jax.jit
        def errors(state, batch, key):
            m = nnx.merge(graphdef, state)
            out = {"val_l_act": action_loss(m(batch, use_events=use_events, deterministic=True).actions,
                                            batch.actions)}
            if not cfg.blind:
                k_rgb, k_wrist = jax.random.split(key)
                on = jnp.ones((batch.rgb.shape[0],), bool)
                which = jnp.full((batch.rgb.shape[0],), severe, jnp.int32)
                wrist = None if batch.wrist is None else low_light_images(batch.wrist, k_wrist, on, which)
                dark = batch.replace(rgb=low_light_images(batch.rgb, k_rgb, on, which), wrist=wrist)
                out["val_l_act_ll_severe"] = action_loss(
                    m(dark, use_events=use_events, deterministic=True).actions, batch.actions)
            if use_events and not cfg.blind:
                out["val_l_act_no_events"] = action_loss(m(batch, use_events=False, deterministic=True).actions,
                                                         batch.actions)
            return out

        cache["fn"] = errors
        return errors

    def eval_fn(model, step) -> dict:
        graphdef, state = nnx.split(model)
        fn = compiled(graphdef, model.cfg)
        sums: dict = {}
        for i, c in enumerate(chunks):
            b = data.get(c, with_events=use_events)
            fields = {f: (None if getattr(b, f) is None else jnp.asarray(getattr(b, f)))
                      for f in ("rgb", "proprio", "tokens", "token_mask", "events", "wrist", "actions")}
            b = b.replace(**fields, future_prei=None)
            for k, v in jax.device_get(fn(state, b, jax.random.fold_in(jax.random.key(seed), i))).items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(c)
        return {k: v / idx.size for k, v in sums.items()}

    eval_fn.anchors = int(idx.size)  # type: ignore[attr-defined]
    return eval_fn


def held_out_curve(eval_rows) -> dict:
    """``{"val_step": [steps], key: [values or None], ...}`` of a stage's held-out evaluations (``metrics.jsonl``
    rows of kind "eval", in step order; step = optimiser steps done), for the report's ``curves``; ``{}``
    when no row has a held-out key (e.g. stage 2, whose "eval" rows are its distillation metrics)."""
    rows = sorted((r for r in eval_rows if any(k in r for k in VAL_KEYS)), key=lambda r: r["step"])
    if not rows:
        return {}
    keys = [k for k in VAL_KEYS if any(k in r for r in rows)]
    return {"val_step": [float(r["step"]) + 1.0 for r in rows], **{k: [r.get(k) for r in rows] for k in keys}}


def held_out_summary(eval_rows) -> dict:
    """The last held-out evaluation of a stage: ``{"step": steps done, key: value, ...}`` (``{}`` without one)."""
    rows = [r for r in eval_rows if any(k in r for k in VAL_KEYS)]
    if not rows:
        return {}
    last = max(rows, key=lambda r: r["step"])
    return {"step": int(last["step"]) + 1, **{k: float(last[k]) for k in VAL_KEYS if k in last}}


__all__ = ["VAL_KEYS", "held_out_curve", "held_out_summary", "make_action_eval_fn", "pick_anchors"]
