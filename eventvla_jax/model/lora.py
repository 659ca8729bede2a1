"""Folding LoRA adapters into their base weights for inference.

A fine-tuned :class:`~eventvla_jax.model.layers.LoRALinear` computes
``x W + b + (alpha / r) (x A) B``: three matmuls where one would do.  :func:`merge_lora` returns a
copy of a model whose adapted layers hold ``W' = W + (alpha / r) A B`` (computed in float32 at the
highest matmul precision, stored in the kernel's dtype) and no adapter, so a policy call runs one
matmul per projection.  At batch 1 on a GPU the call is bound by its number of kernels
(BENCHMARKS.md, "Latency, three ways"), and the adapters are 2 of every 3 matmuls of the LoRA
projections.  The copy is for inference: it has no ``nnx.LoRAParam`` left to train, and its
checkpoint layout differs from the training model's (save the training model, merge when
deploying).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from .layers import LoRALinear

__all__ = ["merge_lora", "lora_layers"]


def lora_layers(model: nnx.Module) -> list:
    """``(path, LoRALinear)`` of every layer of ``model`` that carries an adapter (rank > 0)."""
    if not isinstance(model, nnx.Module):
        raise ValueError(f"model must be an nnx.Module, got {type(model).__name__}")
    return [(p, m) for p, m in nnx.iter_modules(model) if isinstance(m, LoRALinear) and m.rank > 0]


def merge_lora(model: nnx.Module) -> nnx.Module:
    """A copy of ``model`` with every LoRA adapter folded into its base kernel (see the module doc).

    The input model is not modified.  A model without adapters is returned as an (unchanged) copy.
    Raises ValueError for anything but an ``nnx.Module`` and for non-finite merged weights.
    """
    lora_layers(model)  # type check
    out = nnx.clone(model)
    for path, m in lora_layers(out):
        w = m.kernel[...]
        delta = jnp.matmul(m.lora_a[...].astype(jnp.float32), m.lora_b[...].astype(jnp.float32),
                           precision=jax.lax.Precision.HIGHEST)
        merged = w.astype(jnp.float32) + jnp.float32(m.scale) * delta
        if not bool(jnp.all(jnp.isfinite(merged))):
            raise ValueError(f"merge_lora: non-finite merged kernel at {'/'.join(map(str, path))}")
        m.kernel = nnx.Param(merged.astype(w.dtype))
        m.lora_a = None
        m.lora_b = None
        m.rank = 0
        m.scale = 0.0
    return out
