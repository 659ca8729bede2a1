"""Shared, cached builders and jitted functions for the model tests (compile once per config)."""

from __future__ import annotations

import functools

import numpy as np
import jax.numpy as jnp
from flax import nnx

from eventvla_jax.model import Batch, EventVLAPolicy, get_config

TINY = get_config("tiny")
B = 2

# One config per row below; together every value of every ablation axis appears at least once.
VARIANTS = {
    "routed-full-prei-full": TINY,
    # the RGB-only model, without LoRA (compared bit-exactly with the LoRA'd routed model's RGB path)
    "none-nolora": get_config("tiny", fusion="none", lora_rank=0),
    "unified-nocommon-ts-nomask-subpixel": get_config("tiny", fusion="unified", queries="no_common",
                                                      event_repr="time_surface", aux="no_mask",
                                                      event_head_upsample="subpixel", event_head_final_scale=1),
    "adapter-noevent-count-full-wrist-deconv": get_config("tiny", fusion="adapter", queries="no_event",
                                                          event_repr="count", use_wrist=True,
                                                          event_head_upsample="deconv", event_head_final_scale=1),
    "routed-noevent-ts-none": get_config("tiny", queries="no_event", event_repr="time_surface", aux="none"),
}


@functools.lru_cache(maxsize=None)
def model_for(cfg, seed: int = 0) -> EventVLAPolicy:
    """A cached model: do not mutate it in a test (``nnx.clone`` it first)."""
    return EventVLAPolicy(cfg, rngs=nnx.Rngs(seed))


@functools.lru_cache(maxsize=None)
def batch_for(cfg, seed: int = 0, batch_size: int = B) -> Batch:
    """A valid random batch drawn with NumPy (no XLA compile per config), as jnp arrays."""
    rng = np.random.default_rng(seed)
    s, b, L, K = cfg.image_size, batch_size, cfg.max_text_len, cfg.chunk_len

    def sparse(shape, count=False):
        on = rng.random(shape[:-1] + (1,)) < 0.15
        val = rng.integers(1, 6, shape) if count else rng.uniform(0.05, 1.0, shape)
        return jnp.asarray(np.where(on, val, 0.0), jnp.float32)

    lengths = rng.integers(1, L + 1, (b, 1))
    mask = np.arange(L)[None] < lengths
    return Batch(
        rgb=jnp.asarray(rng.random((b, s, s, 3)), jnp.float32),
        wrist=jnp.asarray(rng.random((b, s, s, 3)), jnp.float32) if cfg.use_wrist else None,
        proprio=jnp.asarray(rng.normal(size=(b, cfg.proprio_dim)), jnp.float32),
        tokens=jnp.asarray(np.where(mask, rng.integers(2, cfg.vocab_size, (b, L)), 0), jnp.int32),
        token_mask=jnp.asarray(mask),
        events=sparse((b, cfg.history_len, s, s, cfg.event_channels), cfg.event_repr == "count"),
        actions=jnp.asarray(rng.uniform(-1, 1, (b, K, cfg.action_dim)), jnp.float32),
        future_prei=sparse((b, K, s, s, 3)),
    )


@functools.partial(nnx.jit, static_argnums=(2,))
def forward(model, batch, use_events):
    return model(batch, use_events=use_events)


@functools.partial(nnx.jit, static_argnums=(2,))
def features(model, batch, use_events):
    return model.features(batch, use_events=use_events)
