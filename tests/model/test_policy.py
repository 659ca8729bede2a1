"""EventVLAPolicy: variants, RGB-path equivalence, routing isolation, LoRA, filters, a training step."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.model import (NEW_MODULES, STAGES, EventVLAPolicy, PolicyOutput, backbone_filter,
                                count_params, frozen_filter, get_config, param_count, synthetic_batch,
                                trainable_filter)
from eventvla_jax.train import compute_loss, total_loss

from .common import TINY, VARIANTS, B, batch_for, features, forward, model_for


def _randomize(model, filt, seed, scale=0.5):
    """Replace every leaf of ``nnx.state(model, filt)`` by N(0, scale^2) noise (in place; NumPy draws,
    so no XLA kernel is compiled per shape)."""
    st = nnx.state(model, filt)
    leaves, treedef = jax.tree_util.tree_flatten(st)
    assert leaves, "the filter selected nothing"
    rng = np.random.default_rng(seed)
    new = [jnp.asarray(scale * rng.normal(size=x.shape), x.dtype) for x in leaves]
    nnx.update(model, jax.tree_util.tree_unflatten(treedef, new))


def _other_events(cfg, batch, seed=7):
    ev = batch_for(cfg, seed).events
    assert not np.array_equal(np.asarray(ev), np.asarray(batch.events))
    return batch.replace(events=ev)


# --------------------------------------------------------------------------------------------
# every variant builds and gives well-shaped, finite outputs
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_forward(name):
    cfg = VARIANTS[name]
    model = model_for(cfg)
    batch = batch_for(cfg).validate(cfg, training=True)
    out = forward(model, batch, True)
    assert isinstance(out, PolicyOutput)
    s, k = cfg.image_size, cfg.chunk_len
    assert out.actions.shape == (B, k, 7) and out.actions.dtype == jnp.float32
    a = np.asarray(out.actions)
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    if cfg.aux == "none":
        assert out.future_prei is None and model.event_head is None
    else:
        f = np.asarray(out.future_prei)
        assert f.shape == (B, k, s, s, 3) and np.all(np.isfinite(f)) and f.min() >= 0 and f.max() <= 1
    if cfg.fusion == "routed":
        t = cfg.context_len(cfg.max_text_len)
        assert out.gate.shape == (B, t, cfg.width)
        g = np.asarray(out.gate)
        assert np.all((g > 0) & (g < 1))
    else:
        assert out.gate is None
    if cfg.fusion == "none":
        assert model.event_encoder is None and model.interface is None
    # the query groups exist exactly as configured
    assert (model.queries.common is None) == (cfg.queries == "no_common")
    assert (model.queries.event is None) == (cfg.queries == "no_event")


def test_depth_to_space_matches_numpy():
    from eventvla_jax.model.heads import depth_to_space

    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 3, 4, 4 * 5)).astype(np.float32)
    ref = np.zeros((2, 6, 8, 5))
    for y in range(3):
        for xx in range(4):
            for i in range(2):
                for j in range(2):
                    ref[:, 2 * y + i, 2 * xx + j, :] = x[:, y, xx, (2 * i + j) * 5:(2 * i + j + 1) * 5]
    np.testing.assert_array_equal(np.asarray(depth_to_space(jnp.asarray(x), 2)), ref)


def test_event_head_upsample_choice_is_validated():
    with pytest.raises(ValueError, match="event_head_upsample"):
        get_config("tiny", event_head_upsample="bilinear")


def test_synthetic_batch_is_valid():
    cfg = VARIANTS["adapter-noevent-count-full-wrist-deconv"]
    batch = jax.jit(synthetic_batch, static_argnums=(0, 2))(cfg, jax.random.key(0), 3)
    batch.validate(cfg, training=True)
    assert batch.wrist.shape == batch.rgb.shape and batch.events.shape[-1] == 2
    ev = np.asarray(batch.events)
    assert 0.02 < np.mean(ev > 0) < 0.3 and set(np.unique(ev)) <= {0.0, 1.0, 2.0, 3.0, 4.0, 5.0}
    m = np.asarray(batch.token_mask)
    assert m[:, 0].all() and np.all(np.asarray(batch.tokens)[~m] == 0)
    with pytest.raises(ValueError, match="batch_size"):
        synthetic_batch(cfg, jax.random.key(0), 0)


def test_bf16_compute_with_f32_weights():
    cfg = get_config("tiny", dtype=jnp.bfloat16)
    assert cfg.dtype == "bfloat16" and cfg.param_dtype == "float32"
    model = model_for(cfg)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(nnx.state(model, nnx.Param)))
    out = forward(model, batch_for(cfg), True)
    assert out.actions.dtype == jnp.float32 and out.future_prei.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(out.actions))) and np.all(np.isfinite(np.asarray(out.future_prei)))
    # same weights in f32 give close (not identical) actions
    ref = forward(model_for(TINY), batch_for(TINY), True)
    assert np.max(np.abs(np.asarray(out.actions) - np.asarray(ref.actions))) < 0.1


# --------------------------------------------------------------------------------------------
# use_events=False reproduces the RGB pathway
# --------------------------------------------------------------------------------------------

def test_zero_init_interface_starts_at_rgb_model():
    """W_o of the cross-attention is zero at init, so events change nothing until it is trained."""
    model, batch = model_for(TINY), batch_for(TINY)
    on, off = forward(model, batch, True), forward(model, batch, False)
    np.testing.assert_allclose(np.asarray(on.actions), np.asarray(off.actions), rtol=0, atol=1e-6)
    assert off.gate is None and on.gate is not None


def test_use_events_false_ignores_event_params_and_input():
    model, batch = model_for(TINY), batch_for(TINY)
    other = nnx.clone(model)
    _randomize(other, nnx.All(nnx.Param, nnx.Any(nnx.PathContains("event_encoder"), nnx.PathContains("interface"))),
               3)
    batch2 = _other_events(TINY, batch)
    ref = forward(model, batch, False)
    got = forward(other, batch2, False)
    np.testing.assert_array_equal(np.asarray(ref.actions), np.asarray(got.actions))
    np.testing.assert_array_equal(np.asarray(ref.future_prei), np.asarray(got.future_prei))
    # ... while with events on, the randomised interface and the new events do change the output
    on = forward(other, batch2, True)
    assert np.max(np.abs(np.asarray(on.actions) - np.asarray(ref.actions))) > 1e-4
    assert np.max(np.abs(np.asarray(on.future_prei) - np.asarray(ref.future_prei))) > 1e-4


def test_fusion_none_is_bit_exact_rgb_path_of_routed():
    """fusion="none" without LoRA == RGB path of the routed model with LoRA at init (B = 0), bit for bit:
    the event modules are skipped and the zero LoRA update adds exactly 0."""
    routed, none = model_for(TINY), nnx.clone(model_for(VARIANTS["none-nolora"]))
    assert none.event_encoder is None and none.interface is None and none.event_head is None
    assert count_params(nnx.state(none, nnx.LoRAParam)) == 0 < count_params(nnx.state(routed, nnx.LoRAParam))
    for name in ("backbone", "queries", "action_head"):
        nnx.update(getattr(none, name), nnx.state(getattr(routed, name), nnx.Not(nnx.LoRAParam)))
    batch = batch_for(TINY)
    a_none = forward(none, batch, True).actions  # use_events (and the events) have no effect for "none"
    a_routed = forward(routed, batch, False).actions
    np.testing.assert_array_equal(np.asarray(a_none), np.asarray(a_routed))
    assert param_count(none) < param_count(routed)


def test_event_tokens_never_enter_backbone_for_routed():
    model = nnx.clone(model_for(TINY))
    _randomize(model, nnx.All(nnx.Param, nnx.PathContains("interface")), 5)
    batch = batch_for(TINY)
    f1, f2 = features(model, batch, True), features(model, _other_events(TINY, batch), True)
    np.testing.assert_array_equal(np.asarray(f1.z_lm), np.asarray(f2.z_lm))
    np.testing.assert_array_equal(np.asarray(f1.q_action), np.asarray(f2.q_action))
    assert np.max(np.abs(np.asarray(f1.z_fused) - np.asarray(f2.z_fused))) > 1e-4
    # the fused tokens carry the event information into both routes
    t = f1.z_fused.shape[1]
    assert f1.z_act.num_context == t and f1.z_act.tokens.shape[1] == t + TINY.n_common + TINY.n_action
    assert f1.z_evt.tokens.shape[1] == t + TINY.n_common + TINY.n_event


def test_event_tokens_do_enter_backbone_for_unified():
    cfg = VARIANTS["unified-nocommon-ts-nomask-subpixel"]
    model, batch = model_for(cfg), batch_for(cfg)
    f1, f2 = features(model, batch, True), features(model, _other_events(cfg, batch), True)
    assert np.max(np.abs(np.asarray(f1.z_lm) - np.asarray(f2.z_lm))) > 1e-4
    assert f1.z_lm.shape == (B, cfg.context_len(cfg.max_text_len), cfg.width)


# --------------------------------------------------------------------------------------------
# LoRA and trainable filters
# --------------------------------------------------------------------------------------------

def test_lora_update_is_zero_at_init_and_trainable():
    """At init every LoRA B is 0 (the adapted model equals the base; see the bit-exact test above);
    moving B changes the output, moving A alone does not."""
    lora = model_for(TINY)
    bs = jax.tree_util.tree_leaves(nnx.state(lora, nnx.All(nnx.LoRAParam, nnx.PathContains("lora_b"))))
    assert len(bs) == 6 * (TINY.num_layers + TINY.vision_layers) and all(not np.any(np.asarray(b)) for b in bs)
    batch = batch_for(TINY)
    ref = np.asarray(forward(lora, batch, True).actions)
    only_a = nnx.clone(lora)
    _randomize(only_a, nnx.All(nnx.LoRAParam, nnx.PathContains("lora_a")), 8)
    np.testing.assert_array_equal(np.asarray(forward(only_a, batch, True).actions), ref)
    moved = nnx.clone(lora)
    _randomize(moved, nnx.All(nnx.LoRAParam, nnx.PathContains("lora_b")), 9, 0.05)
    assert np.max(np.abs(np.asarray(forward(moved, batch, True).actions) - ref)) > 1e-4


def _n(model, filt):
    return count_params(nnx.state(model, filt))


def test_trainable_filters_select_the_right_params():
    model = model_for(TINY)
    total = _n(model, nnx.Param)
    lora = _n(model, nnx.LoRAParam)
    # LoRA on q, k, v, o (d x d) and fc1, fc2 (d x 4d) of each of the vision + LM blocks
    d, r = TINY.width, TINY.lora_rank
    per_block = 4 * (2 * d * r) + 2 * (d * r + r * 4 * d)
    assert lora == per_block * (TINY.num_layers + TINY.vision_layers)
    sub = {name: _n(getattr(model, name), nnx.Param) for name in ("backbone",) + NEW_MODULES}
    assert sum(sub.values()) == total and all(v > 0 for v in sub.values())
    assert _n(model, trainable_filter("pretrain_rgb")) == total - lora
    assert _n(model, trainable_filter("distill_events")) == sub["event_encoder"]
    new = sum(sub[n] for n in NEW_MODULES)
    assert _n(model, trainable_filter("train_eventvla")) == lora + new
    assert _n(model, backbone_filter()) == sub["backbone"] - lora
    assert _n(model, backbone_filter(include_lora=True)) == sub["backbone"]
    for stage in STAGES:
        assert _n(model, trainable_filter(stage)) + _n(model, frozen_filter(stage)) == total
    # no backbone base weight is trainable in stage 3
    paths = [p for p, _ in nnx.to_flat_state(nnx.state(model, trainable_filter("train_eventvla")))]
    assert not any(p[0] == "backbone" and p[-1] not in ("lora_a", "lora_b") for p in paths)
    with pytest.raises(ValueError, match="pretrain_rgb"):
        trainable_filter("finetune")


def test_gradient_step_decreases_loss_and_freezes_backbone():
    cfg = TINY
    model = nnx.clone(model_for(cfg))
    batch = batch_for(cfg, 11)
    step = jnp.int32(cfg.aux_warmup_steps)  # aux terms at full weight
    filt = trainable_filter("train_eventvla")
    frozen_before = jax.tree_util.tree_map(np.asarray, nnx.state(model, frozen_filter("train_eventvla")))

    @nnx.jit
    def sgd_step(m, b):
        (loss, metrics), grads = nnx.value_and_grad(compute_loss, argnums=nnx.DiffState(0, filt), has_aux=True)(
            m, b, step, cfg)
        params = nnx.state(m, filt)
        nnx.update(m, jax.tree_util.tree_map(lambda p, g: p - 0.003 * g, params, grads))
        return loss, metrics

    losses = []
    for _ in range(4):
        loss, metrics = sgd_step(model, batch)
        losses.append(float(loss))
    assert np.all(np.diff(losses) < 0), losses
    # compute_loss == total_loss(model(batch)) on the initial parameters
    ref, _ = jax.jit(total_loss, static_argnums=(3,))(forward(model_for(cfg), batch, True), batch, step, cfg)
    assert losses[0] == pytest.approx(float(ref), rel=1e-5)
    assert set(metrics) >= {"l_act", "l_evt", "l_deriv", "w_evt", "w_deriv"}
    assert float(metrics["w_evt"]) == pytest.approx(cfg.lambda_evt)
    assert all(np.isfinite(losses)) and losses[-1] < losses[0] - 0.05, losses
    frozen_after = nnx.state(model, frozen_filter("train_eventvla"))
    jax.tree_util.tree_map(np.testing.assert_array_equal, frozen_before,
                           jax.tree_util.tree_map(np.asarray, frozen_after))
    # the zero-initialised cross-attention output projection has started to move
    assert float(jnp.max(jnp.abs(model.interface.cross.o.kernel[...]))) > 0


# --------------------------------------------------------------------------------------------
# failure paths
# --------------------------------------------------------------------------------------------

def _bad(batch, **kw):
    return batch.replace(**kw)


@pytest.mark.parametrize("field,make,msg", [
    ("rgb", lambda b: b.rgb[:, :16], "rgb"),
    ("rgb", lambda b: b.rgb.astype(jnp.float16), "float32"),
    ("rgb", lambda b: b.rgb * 2.0 + 0.5, "<= 1.0"),
    ("proprio", lambda b: b.proprio[:, :7], "proprio"),
    ("proprio", lambda b: b.proprio.at[0, 0].set(jnp.nan), "non-finite"),
    ("tokens", lambda b: b.tokens.at[0, 0].set(TINY.vocab_size), "tokens"),
    ("tokens", lambda b: b.tokens.astype(jnp.int16), "int32"),
    ("token_mask", lambda b: b.token_mask[:, :3], "token_mask"),
    ("events", lambda b: b.events[..., :2], "events"),
    ("events", lambda b: b.events[:, :4], "events"),
    ("events", lambda b: None, "required"),
    ("actions", lambda b: b.actions * 3.0, "actions"),
    ("actions", lambda b: None, "actions"),
    ("future_prei", lambda b: b.future_prei[:, :4], "future_prei"),
    ("future_prei", lambda b: None, "future_prei"),
    ("wrist", lambda b: b.rgb, "use_wrist=False"),
])
def test_batch_validate_rejects(field, make, msg):
    batch = batch_for(TINY)
    batch.validate(TINY, training=True)
    with pytest.raises(ValueError, match=msg):
        _bad(batch, **{field: make(batch)}).validate(TINY, training=True)


def test_batch_validate_wrist_and_text_length():
    cfg = VARIANTS["adapter-noevent-count-full-wrist-deconv"]
    batch = batch_for(cfg).validate(cfg, training=True)
    with pytest.raises(ValueError, match="wrist"):
        batch.replace(wrist=None).validate(cfg)
    long_tokens = jnp.zeros((B, cfg.max_text_len + 1), jnp.int32)
    with pytest.raises(ValueError, match="max_text_len"):
        batch.replace(tokens=long_tokens, token_mask=long_tokens > 0).validate(cfg)
    # counts may exceed 1, PREI may not
    assert float(jnp.max(batch.events)) > 1.0
    with pytest.raises(ValueError, match="events"):
        batch_for(TINY).replace(events=batch_for(TINY).events + 1.5).validate(TINY)


def test_model_call_errors():
    model, batch = model_for(TINY), batch_for(TINY)
    with pytest.raises(ValueError, match="Batch.events"):
        model(batch.replace(events=None), use_events=True)
    with pytest.raises(ValueError, match="Python bool"):
        model(batch, use_events=jnp.bool_(True))
    drop = EventVLAPolicy(get_config("tiny", dropout=0.1), rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="PRNG key"):
        drop(batch, deterministic=False)
    with pytest.raises(ValueError, match="PolicyConfig"):
        EventVLAPolicy({"width": 64}, rngs=nnx.Rngs(0))


def test_blind_policy_ignores_the_images():
    """blind=True: other RGB gives bit-identical outputs; the same weights without blind do depend on it."""
    cfg = TINY.replace(blind=True)
    model = nnx.clone(model_for(TINY))
    blind = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
    nnx.update(blind, nnx.state(model))
    batch = batch_for(TINY)
    other = batch.replace(rgb=batch_for(TINY, seed=5).rgb)
    a = forward(blind, batch, True).actions
    b = forward(blind, other, True).actions
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    seeing = forward(model, batch, True).actions
    assert np.max(np.abs(np.asarray(forward(model, other, True).actions) - np.asarray(seeing))) > 1e-5


@functools.partial(nnx.jit, static_argnums=(2,))
def _forward_keep(model, batch, use_events, keep):
    return model(batch, use_events=use_events, event_keep=keep)


@pytest.mark.parametrize("name", ["routed-full-prei-full", "unified-nocommon-ts-nomask-subpixel",
                                  "adapter-noevent-count-full-wrist-deconv"])
def test_event_keep_gives_each_sample_the_on_or_off_model(name):
    """Pathway dropout (TrainConfig.event_path_dropout): a sample with event_keep False gets the
    use_events=False output, one with True the use_events=True output, in one batch."""
    cfg = VARIANTS[name]
    model = nnx.clone(model_for(cfg))
    _randomize(model, nnx.All(nnx.Param, nnx.PathContains("interface")), 11)
    batch = batch_for(cfg)
    on, off = forward(model, batch, True), forward(model, batch, False)
    assert np.max(np.abs(np.asarray(on.actions) - np.asarray(off.actions))) > 1e-4  # the events matter
    got = _forward_keep(model, batch, True, jnp.array([True, False]))
    np.testing.assert_allclose(np.asarray(got.actions[0]), np.asarray(on.actions[0]), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(got.actions[1]), np.asarray(off.actions[1]), rtol=0, atol=1e-5)
    if got.future_prei is not None:
        np.testing.assert_allclose(np.asarray(got.future_prei[1]), np.asarray(off.future_prei[1]), rtol=0, atol=1e-5)
    both = _forward_keep(model, batch, False, jnp.array([True, True]))  # ignored with the pathway off
    np.testing.assert_allclose(np.asarray(both.actions), np.asarray(off.actions), rtol=0, atol=1e-6)


def test_event_keep_is_checked():
    model, batch = model_for(TINY), batch_for(TINY)
    with pytest.raises(ValueError, match=r"event_keep must be a \(B,\) = \(2,\) bool array"):
        model(batch, event_keep=jnp.ones((3,), bool))
    with pytest.raises(ValueError, match="event_keep must be"):
        model(batch, event_keep=jnp.ones((2,), jnp.float32))
