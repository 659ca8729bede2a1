"""model.merge_lora: adapters folded into the kernels for inference.  The merged copy computes the
same policy call as the adapted model (adapters made non-zero first, so the test can fail), has no
LoRA parameters left, leaves the original untouched, and compiles to fewer kernels; each merged
kernel equals a float64 NumPy ``W + (alpha / r) A B``."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.eval import inference as inf
from eventvla_jax.model import EventVLAPolicy, LoRALinear, get_config, lora_layers, merge_lora, synthetic_batch

CFG = get_config("tiny", fusion="routed", aux="none", image_size=16, history_len=1, chunk_len=4, num_layers=1)


@pytest.fixture(scope="module")
def adapted():
    """A tiny routed policy whose LoRA B matrices are random (as after fine-tuning)."""
    m = EventVLAPolicy(CFG, rngs=nnx.Rngs(3))
    for i, (_, layer) in enumerate(lora_layers(m)):
        layer.lora_b[...] = 0.1 * jax.random.normal(jax.random.key(i), layer.lora_b[...].shape)
    return m


def test_merged_policy_call_equals_the_adapted_one(adapted):
    merged = merge_lora(adapted)
    assert lora_layers(adapted) and not lora_layers(merged)
    assert not jax.tree.leaves(nnx.state(merged, nnx.LoRAParam))
    b = synthetic_batch(CFG, jax.random.key(5), 2, with_targets=False)
    for use_events in (True, False):
        bb = b if use_events else b.replace(events=None)
        want = np.asarray(adapted(bb, use_events=use_events).actions)
        got = np.asarray(merged(bb, use_events=use_events).actions)
        np.testing.assert_allclose(got, want, atol=2e-5)
        base = EventVLAPolicy(CFG, rngs=nnx.Rngs(3))  # same weights, adapters B = 0
        assert np.abs(np.asarray(base(bb, use_events=use_events).actions) - want).max() > 1e-3
    # fewer kernels in the compiled call: two matmuls fewer per adapted projection
    k_ad = inf.kernel_counts(inf.make_policy_fn(adapted, True).lower(b).compile().as_text())["total"]
    k_mg = inf.kernel_counts(inf.make_policy_fn(merged, True).lower(b).compile().as_text())["total"]
    assert k_mg < k_ad


def test_merged_kernels_match_numpy_and_the_original_is_untouched(adapted):
    before = {p: np.asarray(layer.kernel[...]) for p, layer in lora_layers(adapted)}
    merged = merge_lora(adapted)
    mods = dict(nnx.iter_modules(merged))
    for path, layer in lora_layers(adapted):
        a = np.asarray(layer.lora_a[...], np.float64)
        bm = np.asarray(layer.lora_b[...], np.float64)
        ref = np.asarray(layer.kernel[...], np.float64) + layer.scale * (a @ bm)
        out = mods[path]
        assert isinstance(out, LoRALinear) and out.rank == 0 and out.lora_a is None
        assert out.kernel[...].dtype == layer.kernel[...].dtype
        np.testing.assert_allclose(np.asarray(out.kernel[...], np.float64), ref, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(layer.kernel[...]), before[path])
        assert layer.rank > 0 and layer.lora_b is not None


def test_merge_lora_bad_input():
    with pytest.raises(ValueError, match="must be an nnx.Module"):
        merge_lora({"kernel": np.zeros(3)})
    lin = LoRALinear(4, 3, rank=2, rngs=nnx.Rngs(0))
    lin.lora_b[...] = jnp.full((2, 3), jnp.inf)
    with pytest.raises(ValueError, match="non-finite merged kernel"):
        merge_lora(lin)
    plain = LoRALinear(4, 3, rank=0, rngs=nnx.Rngs(0))
    np.testing.assert_array_equal(np.asarray(merge_lora(plain).kernel[...]), np.asarray(plain.kernel[...]))
