"""Layers against float64 NumPy references: LoRALinear, Attention, patchify, encoder grids."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.model import Attention, LoRALinear, patchify

from .common import TINY, batch_for, features, model_for


def _np(x):
    return np.asarray(x, np.float64)


# Full-f32 matmuls for the reference comparisons (GPUs default to TF32 for float32 dots).
highest = jax.default_matmul_precision("highest")


@highest
def test_lora_linear_matches_reference():
    # shapes of the tiny model's layers, so the eager init reuses compiled kernels
    d, r = TINY.width, TINY.lora_rank
    layer = LoRALinear(d, d, rank=r, alpha=4.0, rngs=nnx.Rngs(0))
    x = jnp.asarray(np.random.default_rng(1).normal(size=(4, d)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(layer.lora_b[...]), 0.0)
    base = _np(x) @ _np(layer.kernel[...]) + _np(layer.bias[...])
    np.testing.assert_allclose(_np(layer(x)), base, rtol=1e-5, atol=1e-6)
    layer.lora_b[...] = jnp.asarray(np.random.default_rng(2).normal(size=(r, d)), jnp.float32)
    ref = base + (4.0 / r) * (_np(x) @ _np(layer.lora_a[...])) @ _np(layer.lora_b[...])
    np.testing.assert_allclose(_np(layer(x)), ref, rtol=1e-5, atol=1e-5)
    assert isinstance(layer.lora_a, nnx.LoRAParam) and isinstance(layer.kernel, nnx.Param)
    assert not isinstance(layer.kernel, nnx.LoRAParam)
    assert LoRALinear(d, d, rank=0, rngs=nnx.Rngs(0)).lora_a is None


def _attention_ref(x, kv, mask, att):
    h, dh = att.num_heads, att.head_dim

    def lin(m, a):
        return _np(a) @ _np(m.kernel[...]) + _np(m.bias[...])

    q, k, v = lin(att.q, x), lin(att.k, kv), lin(att.v, kv)
    b, tq = x.shape[0], x.shape[1]
    out = np.zeros((b, tq, h * dh))
    for bi in range(b):
        for hi in range(h):
            sl = slice(hi * dh, (hi + 1) * dh)
            logits = q[bi, :, sl] @ k[bi, :, sl].T / np.sqrt(dh)
            logits = np.where(mask[bi][None, :], logits, -np.inf)
            w = np.exp(logits - logits.max(-1, keepdims=True))
            w /= w.sum(-1, keepdims=True)
            out[bi, :, sl] = w @ v[bi, :, sl]
    return out @ _np(att.o.kernel[...]) + _np(att.o.bias[...])


@highest
@pytest.mark.parametrize("impl", ["einsum", "xla"])
def test_cross_attention_matches_reference_with_mask(impl):
    d = TINY.width
    att = Attention(d, 4, impl=impl, rngs=nnx.Rngs(0))
    for lin in (att.q, att.k, att.v, att.o):  # non-zero biases, so they are checked too
        lin.bias[...] = jnp.asarray(np.random.default_rng(3).normal(size=(d,)), jnp.float32)
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(2, 3, d)), jnp.float32)
    kv = jnp.asarray(rng.normal(size=(2, 5, d)), jnp.float32)
    mask = np.array([[1, 1, 1, 0, 0], [1, 0, 1, 1, 1]], bool)
    run = nnx.jit(lambda a, x, kv, m: a(x, kv, m))
    np.testing.assert_allclose(_np(run(att, x, kv, jnp.asarray(mask))), _attention_ref(x, kv, mask, att),
                               rtol=1e-4, atol=1e-5)
    zero = Attention(d, 4, zero_init_out=True, impl=impl, rngs=nnx.Rngs(0))
    np.testing.assert_array_equal(np.asarray(run(zero, x, kv, jnp.asarray(mask))), 0.0)


@highest
@pytest.mark.parametrize("masked", [False, True])
def test_fused_attention_pads_to_the_alignment_exactly(masked):
    # self-attention over 9 tokens (odd, as the backbone's 129): the fused path pads q / k / v to
    # 16, masks the padded keys and drops the padded queries; without a key mask the padding alone
    # makes the mask. Same numbers as the float64 reference (the CPU runs it with impl "xla").
    d = TINY.width
    att = Attention(d, 4, impl="xla", rngs=nnx.Rngs(1))
    rng = np.random.default_rng(5)
    x = jnp.asarray(rng.normal(size=(2, 9, d)), jnp.float32)
    mask = rng.random((2, 9)) < 0.7 if masked else np.ones((2, 9), bool)
    mask[:, 0] = True
    run = nnx.jit(lambda a, x, m: a(x, None, m))
    out = run(att, x, jnp.asarray(mask) if masked else None)
    assert out.shape == (2, 9, d)
    np.testing.assert_allclose(_np(out), _attention_ref(x, x, mask, att), rtol=1e-4, atol=1e-5)


def test_patchify_matches_reference():
    x = np.random.default_rng(0).normal(size=(2, 8, 12, 3)).astype(np.float32)
    p = 4
    ref = np.stack([np.stack([x[b, i * p:(i + 1) * p, j * p:(j + 1) * p].reshape(-1)
                              for i in range(2) for j in range(3)]) for b in range(2)])
    np.testing.assert_array_equal(np.asarray(patchify(jnp.asarray(x), p)), ref)


def test_rgb_and_event_patch_grids_match():
    """Distillation pairs: same P and width on both sides; g^e is the mean of the patch tokens."""
    model, batch = model_for(TINY), batch_for(TINY)
    p, d = TINY.num_patches, TINY.width
    shape = lambda f: nnx.eval_shape(f, model, batch).shape  # noqa: E731  (no compile, no allocation)
    assert shape(lambda m, b: m.backbone.vision.encode_patches(b.rgb)) == (2, p, d)
    assert shape(lambda m, b: m.event_encoder.encode_patches(b.events)) == (2, p, d)
    assert shape(lambda m, b: m.event_encoder.encode_patches(b.events, project=False)) == (2, p, TINY.event_width)
    y = np.asarray(features(model, batch, True).event_tokens)
    assert y.shape == (2, 1 + p, d)
    np.testing.assert_allclose(y[:, 0], y[:, 1:].mean(1), rtol=1e-5, atol=1e-6)


def test_attention_impl_errors_before_any_trace():
    from eventvla_jax.model import get_config

    d = TINY.width
    with pytest.raises(ValueError, match="unknown attention impl"):
        Attention(d, 4, impl="flash", rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="no attention dropout"):
        Attention(d, 4, impl="xla", dropout_rate=0.1, rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="bfloat16 or float16"):
        Attention(d, 4, impl="cudnn", rngs=nnx.Rngs(0))
    if jax.default_backend() != "gpu":
        with pytest.raises(ValueError, match="needs a CUDA GPU"):
            Attention(d, 4, impl="cudnn", dtype=jnp.bfloat16, rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="attention_impl"):
        get_config("tiny", attention_impl="flash")
    with pytest.raises(ValueError, match="dtype bfloat16 or float16"):
        get_config("tiny", attention_impl="cudnn")
    with pytest.raises(ValueError, match="no attention dropout"):
        get_config("tiny", attention_impl="xla", dropout=0.1)
