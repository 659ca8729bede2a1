"""ViT-style patch encoders: the RGB encoder of the backbone and the shared patch embedding.

The RGB encoder is part of the *backbone* (pretrained on clean RGB demos, then frozen and
LoRA-adapted).  It is also the frozen visual teacher of event-encoder distillation
(App. A.2): :meth:`VisionEncoder.encode_patches` gives ``(B, P, d)`` patch features on the
same ``(image_size / patch_size)^2`` grid as :meth:`EventEncoder.encode_patches`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from .config import PolicyConfig
from .layers import Transformer

Array = jax.Array


def patchify(x: Array, patch: int) -> Array:
    """``(B, H, W, C) -> (B, (H/p)(W/p), p*p*C)``, patches in row-major order of the grid."""
    b, h, w, c = x.shape
    gh, gw = h // patch, w // patch
    x = x.reshape(b, gh, patch, gw, patch, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, gh * gw, patch * patch * c)


class PatchEmbed(nnx.Module):
    """Non-overlapping ``p x p`` patches -> linear projection + learned 2-D position embedding.

    ``(B, H, W, C) -> (B, P, dim)``.
    """

    def __init__(self, in_channels: int, dim: int, patch: int, num_patches: int, *, dtype=jnp.float32,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        self.patch = patch
        self.dtype = dtype
        self.proj = nnx.Linear(patch * patch * in_channels, dim, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.pos = nnx.Param(0.02 * jax.random.normal(rngs.params(), (num_patches, dim), param_dtype))

    def __call__(self, x: Array) -> Array:
        return self.proj(patchify(x.astype(self.dtype), self.patch)) + self.pos[...].astype(self.dtype)


class VisionEncoder(nnx.Module):
    """RGB patch encoder ``(B, H, W, 3) in [0, 1] -> (B, P, width)``.

    Patch embedding + camera embedding (0 = agentview, 1 = wrist) + ``vision_layers`` pre-LN
    blocks (LoRA-adapted like the rest of the backbone) + final LayerNorm.  Both cameras share
    the weights; they are told apart by the camera embedding.
    """

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.embed = PatchEmbed(3, cfg.width, cfg.patch_size, cfg.num_patches, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.camera = nnx.Param(0.02 * jax.random.normal(rngs.params(), (2, cfg.width), pdt))
        self.encoder = Transformer(cfg.width, cfg.vision_layers, cfg.num_heads, cfg.mlp_ratio, rank=cfg.lora_rank,
                                   alpha=cfg.lora_alpha, dropout_rate=cfg.dropout, attention_impl=cfg.attention_impl,
                                   dtype=dt, param_dtype=pdt,
                                   rngs=rngs)
        self.norm = nnx.LayerNorm(cfg.width, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)

    def encode_patches(self, rgb: Array, camera: int = 0, dropout_key=None) -> Array:
        """``rgb (B, H, W, 3)`` float in [0, 1] -> patch features ``(B, P, width)`` (after the
        final LayerNorm; these are the RGB tokens Z_v of the backbone and the distillation target)."""
        x = self.embed(rgb * 2.0 - 1.0) + self.camera[...][camera].astype(self.dtype)
        return self.norm(self.encoder(x, dropout_key=dropout_key))

    def __call__(self, rgb: Array, dropout_key=None) -> Array:
        return self.encode_patches(rgb, 0, dropout_key)
