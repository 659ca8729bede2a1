"""Event encoder Phi_e (Sec. 3.2, App. A.2).

Input: the event-representation history ``(B, T_h, H, W, C_e)`` (PREI: C_e = 3; time surface /
count: C_e = 2).  Design choice: the ``T_h`` frames are **stacked along channels**
(``(B, H, W, T_h * C_e)``, oldest frame first) and encoded as one image by a small ViT, so the
event patch grid equals the RGB patch grid (same ``patch_size``), giving ``P`` spatial tokens
whatever ``T_h`` is.  The ViT sees the whole history in every patch, i.e. temporal structure
is resolved by the patch projection (early fusion); this keeps the event pathway cheap
(P tokens instead of ``T_h * P``).  ``count`` inputs are unbounded and are compressed with
``log1p`` first; ``prei`` and ``time_surface`` are in [0, 1] and are used as they are.

``U = ViT(x) (B, P, event_width)``; ``z^e_p = W_e u_p (B, P, width)``;
``g^e = mean_p z^e_p``; ``Y^e = [g^e; P^e] (B, 1 + P, width)``.  The learned ``T_pos`` of
Eq. 6 belongs to the interface (it is added to Y^e just before W_k / W_v).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from .config import PolicyConfig
from .layers import Transformer
from .vision import PatchEmbed

Array = jax.Array


class EventEncoder(nnx.Module):
    """Phi_e: ``(B, T_h, H, W, C_e) -> (B, P, width)`` patch tokens (after W_e) and Y^e."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.log_input = cfg.event_repr == "count"
        self.history_len = cfg.history_len
        self.channels = cfg.event_channels
        self.embed = PatchEmbed(cfg.history_len * cfg.event_channels, cfg.event_width, cfg.patch_size,
                                cfg.num_patches, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.encoder = Transformer(cfg.event_width, cfg.event_layers, cfg.event_heads, cfg.mlp_ratio,
                                   dropout_rate=cfg.dropout, attention_impl=cfg.attention_impl, dtype=dt,
                                   param_dtype=pdt, rngs=rngs)
        self.norm = nnx.LayerNorm(cfg.event_width, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.w_e = nnx.Linear(cfg.event_width, cfg.width, dtype=dt, param_dtype=pdt, rngs=rngs)

    def features(self, events: Array, dropout_key=None) -> Array:
        """``events (B, T_h, H, W, C_e)`` -> U ``(B, P, event_width)`` (before W_e)."""
        b, t, h, w, c = events.shape
        x = events.astype(jnp.float32)
        if self.log_input:
            x = jnp.log1p(jnp.maximum(x, 0.0))
        x = jnp.transpose(x, (0, 2, 3, 1, 4)).reshape(b, h, w, t * c)
        return self.norm(self.encoder(self.embed(x), dropout_key=dropout_key))

    def encode_patches(self, events: Array, project: bool = True, dropout_key=None) -> Array:
        """Patch tokens P^e: ``(B, P, width)`` after W_e (``project=True``, comparable with
        ``VisionEncoder.encode_patches`` for distillation) or ``(B, P, event_width)`` before."""
        u = self.features(events, dropout_key)
        return self.w_e(u) if project else u

    def __call__(self, events: Array, dropout_key=None) -> Array:
        """Y^e = [g^e; P^e]: ``(B, 1 + P, width)``, g^e the mean of the projected patch tokens."""
        p = self.encode_patches(events, True, dropout_key)
        return jnp.concatenate([jnp.mean(p, axis=1, keepdims=True), p], axis=1)
