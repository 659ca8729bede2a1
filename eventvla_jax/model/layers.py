"""Transformer building blocks with optional LoRA adapters.

* :class:`LoRALinear` -- ``y = x W + b + (alpha / r) (x A) B``.  ``W, b`` are ``nnx.Param``
  (the frozen base weights once the backbone is pretrained); ``A, B`` are ``nnx.LoRAParam``
  (a subclass of ``nnx.Param``) with ``B = 0`` at init, so an adapted layer equals its base
  layer exactly until ``B`` is trained.  ``rank = 0`` builds no adapter.
* :class:`Attention` -- multi-head (self- or cross-) attention, separate q, k, v, o
  projections (each a :class:`LoRALinear`); logits and softmax in float32.  ``impl`` picks
  the attention core: ``"einsum"`` (two einsums around a float32 softmax, the default),
  ``"xla"`` / ``"cudnn"`` (``jax.nn.dot_product_attention`` with that implementation; cuDNN's
  fused kernel needs a CUDA GPU, bf16/fp16 compute and no attention dropout).
* :class:`MLP`, :class:`Block` (pre-LN transformer block).

All modules take ``dtype`` (compute) and ``param_dtype`` (storage) and cast their inputs to
the compute dtype, so ``dtype=bfloat16, param_dtype=float32`` gives bf16 compute over f32
master weights.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from flax import nnx

from .config import check_attention_impl

Array = jax.Array

default_kernel_init = nnx.initializers.lecun_normal()


def dropout(x: Array, rate: float, key: Optional[Array]) -> Array:
    """Inverted dropout; identity when ``rate == 0`` or ``key is None`` (deterministic)."""
    if rate == 0.0 or key is None:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros_like(x))


def split_key(key: Optional[Array], n: int) -> list[Optional[Array]]:
    """``n`` independent keys from ``key`` (or ``n`` Nones when deterministic)."""
    if key is None:
        return [None] * n
    return list(jax.random.split(key, n))


def masked_mean(x: Array, mask: Optional[Array], axis: int = -2) -> Array:
    """Mean of ``x (..., T, d)`` over tokens where ``mask (..., T)`` is True (all if None)."""
    if mask is None:
        return jnp.mean(x, axis=axis)
    m = mask.astype(x.dtype)[..., None]
    return jnp.sum(x * m, axis=axis) / jnp.maximum(jnp.sum(m, axis=axis), 1.0)


class LoRALinear(nnx.Module):
    """Dense layer ``(..., in) -> (..., out)`` with an optional rank-``r`` LoRA adapter.

    Params: ``kernel (in, out)``, ``bias (out,)`` [nnx.Param]; if ``rank > 0``:
    ``lora_a (in, r)`` ~ N(0, 1/in), ``lora_b (r, out)`` = 0 [nnx.LoRAParam];
    the adapter output is scaled by ``alpha / rank``.
    """

    def __init__(self, in_features: int, out_features: int, *, rank: int = 0, alpha: float = 1.0,
                 use_bias: bool = True, kernel_init=default_kernel_init, dtype=jnp.float32,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        self.in_features = in_features
        self.out_features = out_features
        self.rank = rank
        self.scale = float(alpha) / rank if rank > 0 else 0.0
        self.dtype = dtype
        self.kernel = nnx.Param(kernel_init(rngs.params(), (in_features, out_features), param_dtype))
        self.bias = nnx.Param(jnp.zeros((out_features,), param_dtype)) if use_bias else None
        if rank > 0:
            a = jax.random.normal(rngs.params(), (in_features, rank), param_dtype) / jnp.sqrt(in_features)
            self.lora_a = nnx.LoRAParam(a.astype(param_dtype))
            self.lora_b = nnx.LoRAParam(jnp.zeros((rank, out_features), param_dtype))
        else:
            self.lora_a = None
            self.lora_b = None

    def __call__(self, x: Array) -> Array:
        x = x.astype(self.dtype)
        y = x @ self.kernel[...].astype(self.dtype)
        if self.bias is not None:
            y = y + self.bias[...].astype(self.dtype)
        if self.rank > 0:
            delta = (x @ self.lora_a[...].astype(self.dtype)) @ self.lora_b[...].astype(self.dtype)
            y = y + jnp.asarray(self.scale, self.dtype) * delta
        return y


SEQ_ALIGN = 8  # fused cores get query / key lengths padded to a multiple of this


def fused_attention(q: Array, k: Array, v: Array, key_mask: Optional[Array], impl: str) -> Array:
    """``jax.nn.dot_product_attention`` with ``implementation=impl`` on ``(B, T, heads, head_dim)``
    q / k / v and an optional ``(B, Tk)`` bool key mask; returns ``(B, Tq, heads, head_dim)``.

    Query and key lengths are zero-padded to a multiple of :data:`SEQ_ALIGN`, the padded keys
    masked out and the padded queries' rows dropped, so the result is that of the unpadded call:
    cuDNN's kernel rejects a masked (biased) training call with an odd length (the backbone has
    129 tokens at ``base``).  The mask goes in as ``(B, 1, Tq, Tk)``: cuDNN takes it as a bias of
    the full query length and rejects the broadcastable ``(B, 1, 1, Tk)``.
    """
    b, tq = q.shape[:2]
    tk = k.shape[1]
    pq, pk = -tq % SEQ_ALIGN, -tk % SEQ_ALIGN
    mask = None
    if key_mask is not None or pk:
        valid = jnp.ones((b, tk), bool) if key_mask is None else key_mask.astype(bool)
        valid = jnp.pad(valid, ((0, 0), (0, pk)))  # padded keys are invalid
        mask = jnp.broadcast_to(valid[:, None, None, :], (b, 1, tq + pq, tk + pk))
    pad = lambda a, n: jnp.pad(a, ((0, 0), (0, n), (0, 0), (0, 0))) if n else a
    out = jax.nn.dot_product_attention(pad(q, pq), pad(k, pk), pad(v, pk), mask=mask, implementation=impl)
    return out[:, :tq]


class Attention(nnx.Module):
    """Multi-head attention ``(B, Tq, d_q), (B, Tk, d_kv) -> (B, Tq, d_out)``.

    ``key_mask (B, Tk)`` bool marks valid keys (padding excluded); attention is full
    (bidirectional).  ``zero_init_out=True`` zero-initialises the output projection so the
    block outputs exactly 0 at init.
    """

    def __init__(self, dim: int, num_heads: int, *, kv_dim: Optional[int] = None, out_dim: Optional[int] = None,
                 rank: int = 0, alpha: float = 1.0, zero_init_out: bool = False, dropout_rate: float = 0.0,
                 impl: str = "einsum", dtype=jnp.float32, param_dtype=jnp.float32, rngs: nnx.Rngs):
        kv_dim = dim if kv_dim is None else kv_dim
        check_attention_impl(impl, dtype, dropout_rate)
        self.impl = impl
        out_dim = dim if out_dim is None else out_dim
        if dim % num_heads:
            raise ValueError(f"num_heads={num_heads} must divide dim={dim}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.dropout_rate = dropout_rate
        self.dtype = dtype
        kw = dict(rank=rank, alpha=alpha, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.q = LoRALinear(dim, dim, **kw)
        self.k = LoRALinear(kv_dim, dim, **kw)
        self.v = LoRALinear(kv_dim, dim, **kw)
        out_init = nnx.initializers.zeros_init() if zero_init_out else default_kernel_init
        self.o = LoRALinear(dim, out_dim, kernel_init=out_init, **kw)

    def __call__(self, x: Array, kv: Optional[Array] = None, key_mask: Optional[Array] = None,
                 dropout_key: Optional[Array] = None) -> Array:
        kv = x if kv is None else kv
        b, tq, _ = x.shape
        tk = kv.shape[1]
        h, dh = self.num_heads, self.head_dim
        q = self.q(x).reshape(b, tq, h, dh)
        k = self.k(kv).reshape(b, tk, h, dh)
        v = self.v(kv).reshape(b, tk, h, dh)
        if self.impl != "einsum":
            out = fused_attention(q, k, v, key_mask, self.impl)
            return self.o(out.reshape(b, tq, h * dh))
        logits = jnp.einsum("bqhd,bkhd->bhqk", q, k, preferred_element_type=jnp.float32)
        logits = logits / jnp.sqrt(jnp.float32(dh))
        if key_mask is not None:
            logits = jnp.where(key_mask[:, None, None, :], logits, jnp.float32(-1e30))
        w = jax.nn.softmax(logits, axis=-1).astype(self.dtype)
        w = dropout(w, self.dropout_rate, dropout_key)
        out = jnp.einsum("bhqk,bkhd->bqhd", w, v).reshape(b, tq, h * dh)
        return self.o(out)


class MLP(nnx.Module):
    """``(..., d) -> (..., d)``: Linear(d, hidden) -> GELU -> Linear(hidden, d), LoRA on both."""

    def __init__(self, dim: int, hidden: int, *, rank: int = 0, alpha: float = 1.0, dtype=jnp.float32,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        kw = dict(rank=rank, alpha=alpha, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.fc1 = LoRALinear(dim, hidden, **kw)
        self.fc2 = LoRALinear(hidden, dim, **kw)

    def __call__(self, x: Array) -> Array:
        return self.fc2(jax.nn.gelu(self.fc1(x)))


class Block(nnx.Module):
    """Pre-LN transformer block ``(B, T, d) -> (B, T, d)``:
    ``x + Attn(LN(x))`` then ``x + MLP(LN(x))`` (dropout on both branches when training)."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, *, rank: int = 0, alpha: float = 1.0,
                 dropout_rate: float = 0.0, attention_impl: str = "einsum", dtype=jnp.float32,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        self.dropout_rate = dropout_rate
        self.ln1 = nnx.LayerNorm(dim, epsilon=1e-6, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.attn = Attention(dim, num_heads, rank=rank, alpha=alpha, dropout_rate=dropout_rate,
                              impl=attention_impl, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.ln2 = nnx.LayerNorm(dim, epsilon=1e-6, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
        self.mlp = MLP(dim, int(round(dim * mlp_ratio)), rank=rank, alpha=alpha, dtype=dtype,
                       param_dtype=param_dtype, rngs=rngs)

    def __call__(self, x: Array, key_mask: Optional[Array] = None, dropout_key: Optional[Array] = None) -> Array:
        k_attn, k_res1, k_res2 = split_key(dropout_key, 3)
        x = x + dropout(self.attn(self.ln1(x), key_mask=key_mask, dropout_key=k_attn), self.dropout_rate, k_res1)
        x = x + dropout(self.mlp(self.ln2(x)), self.dropout_rate, k_res2)
        return x


class Transformer(nnx.Module):
    """Stack of ``depth`` :class:`Block` s ``(B, T, d) -> (B, T, d)`` (no final norm)."""

    def __init__(self, dim: int, depth: int, num_heads: int, mlp_ratio: float = 4.0, *, rank: int = 0,
                 alpha: float = 1.0, dropout_rate: float = 0.0, attention_impl: str = "einsum", dtype=jnp.float32,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        self.blocks = nnx.List([
            Block(dim, num_heads, mlp_ratio, rank=rank, alpha=alpha, dropout_rate=dropout_rate,
                  attention_impl=attention_impl, dtype=dtype, param_dtype=param_dtype, rngs=rngs)
            for _ in range(depth)
        ])

    def __call__(self, x: Array, key_mask: Optional[Array] = None, dropout_key: Optional[Array] = None) -> Array:
        for blk, k in zip(self.blocks, split_key(dropout_key, len(self.blocks))):
            x = blk(x, key_mask=key_mask, dropout_key=k)
        return x
