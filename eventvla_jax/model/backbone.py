"""The "pretrained VLA" backbone F_vla (Sec. 3.3, Eq. 4-5): a small pre-LN transformer.

Input sequence ``X_t = [Z_v; z_s; Z_l; Z_a0; Q_c; Q_a; Q_e]`` (for ``fusion="unified"`` the event
tokens are inserted after ``Z_v``):

* ``Z_v (B, P_v, d)``  RGB patch tokens of :class:`VisionEncoder` (agentview, then wrist when
  ``use_wrist``: ``P_v = P`` or ``2P``),
* ``z_s (B, 1, d)``    proprio token (linear map of the 8-D proprio state),
* ``Z_l (B, L, d)``    language tokens (word + position embedding),
* ``Z_a0 (B, K, d)``   learned action placeholders,
* ``Q_*``             learnable queries (:class:`Queries`; *new* modules, not backbone).

Attention is full/bidirectional; padded language tokens are masked out as keys.  Everything
in :class:`Backbone` is a *backbone* parameter (pretrained on RGB, then frozen and LoRA-adapted).
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from flax import nnx

from .config import PolicyConfig
from .language import TextEmbed
from .layers import Transformer
from .vision import VisionEncoder

Array = jax.Array


class Backbone(nnx.Module):
    """RGB/language/proprio embedders + ``num_layers`` LoRA-adapted blocks + final LayerNorm."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        d = cfg.width
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.use_wrist = cfg.use_wrist
        self.vision = VisionEncoder(cfg, rngs=rngs)
        self.proprio = nnx.Linear(cfg.proprio_dim, d, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.text = TextEmbed(cfg, rngs=rngs)
        self.action_tokens = nnx.Param(0.02 * jax.random.normal(rngs.params(), (cfg.chunk_len, d), pdt))
        self.lm = Transformer(d, cfg.num_layers, cfg.num_heads, cfg.mlp_ratio, rank=cfg.lora_rank,
                              alpha=cfg.lora_alpha, dropout_rate=cfg.dropout, attention_impl=cfg.attention_impl,
                              dtype=dt, param_dtype=pdt, rngs=rngs)
        self.final_norm = nnx.LayerNorm(d, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)

    def visual_tokens(self, rgb: Array, wrist: Optional[Array], dropout_key=None) -> Array:
        """Z_v: ``rgb (B, H, W, 3)`` [+ ``wrist (B, H, W, 3)``] in [0, 1] -> ``(B, P_v, d)``.
        Both cameras go through one batched call of the shared encoder."""
        if not self.use_wrist:
            return self.vision.encode_patches(rgb, 0, dropout_key)
        b = rgb.shape[0]
        vis = self.vision
        x = vis.embed(jnp.concatenate([rgb, wrist], axis=0) * 2.0 - 1.0)
        cam = jnp.repeat(vis.camera[...].astype(self.dtype), b, axis=0)  # (2B, d): B x cam0, B x cam1
        z = vis.norm(vis.encoder(x + cam[:, None, :], dropout_key=dropout_key))
        return jnp.concatenate([z[:b], z[b:]], axis=1)

    def context_tokens(self, z_v: Array, proprio: Array, tokens: Array, token_mask: Array) -> tuple[Array, Array]:
        """``[Z_v; z_s; Z_l; Z_a0]`` ``(B, T, d)`` and its key mask ``(B, T)`` bool."""
        b = z_v.shape[0]
        z_s = self.proprio(proprio.astype(self.dtype))[:, None, :]
        z_l = self.text(tokens)
        z_a = jnp.broadcast_to(self.action_tokens[...].astype(self.dtype)[None], (b,) + self.action_tokens.shape)
        x = jnp.concatenate([z_v.astype(self.dtype), z_s, z_l, z_a], axis=1)
        n_v = z_v.shape[1]
        mask = jnp.concatenate([jnp.ones((b, n_v + 1), bool), token_mask.astype(bool),
                                jnp.ones((b, z_a.shape[1]), bool)], axis=1)
        return x, mask

    def __call__(self, x: Array, key_mask: Array, dropout_key=None) -> Array:
        """Residual stream ``h (B, N, d)`` of the blocks (before the final norm; H = final_norm(h))."""
        return self.lm(x, key_mask=key_mask, dropout_key=dropout_key)


class Queries(nnx.Module):
    """Learnable common / action / event queries Q_0^c ``(n_c, d)``, Q_0^a ``(n_a, d)``,
    Q_0^e ``(n_e, d)``; a group with 0 queries (``queries="no_common"`` / ``"no_event"``) is None.
    New (non-backbone) parameters."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        d, pdt = cfg.width, cfg.weight_dtype
        self.dtype = cfg.compute_dtype

        def make(n):
            return nnx.Param(0.02 * jax.random.normal(rngs.params(), (n, d), pdt)) if n > 0 else None

        self.common = make(cfg.num_common_queries)
        self.action = make(cfg.num_action_queries)
        self.event = make(cfg.num_event_queries)

    def __call__(self, batch_size: int) -> tuple[Optional[Array], Optional[Array], Optional[Array]]:
        """``(Q_c, Q_a, Q_e)``, each ``(B, n, d)`` or None."""
        def get(p):
            if p is None:
                return None
            return jnp.broadcast_to(p[...].astype(self.dtype)[None], (batch_size,) + p.shape)
        return get(self.common), get(self.action), get(self.event)
