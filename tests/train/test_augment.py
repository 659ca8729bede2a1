"""Training-batch augmentation (train/augment.py) against float64 NumPy references."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax import degrade
from eventvla_jax.model import get_config, synthetic_batch
from eventvla_jax.train.augment import DARK_LEVELS, augment_batch, shift_images
from eventvla_jax.train.optim import TrainConfig


def _np_shift(x, offsets, pad):
    """Reference: edge-replicated shift, output (y, x) = input (clip(y + dy), clip(x + dx))."""
    x = np.asarray(x, np.float64)
    out = np.empty_like(x)
    h, w = x.shape[-3], x.shape[-2]
    for b, (dy, dx) in enumerate(np.asarray(offsets)):
        ys = np.clip(np.arange(h) + dy, 0, h - 1)
        xs = np.clip(np.arange(w) + dx, 0, w - 1)
        out[b] = x[b][..., ys, :, :][..., :, xs, :]
    return out


@pytest.mark.parametrize("lead", [(), (3,)])
def test_shift_images_matches_reference(lead):
    rng = np.random.default_rng(0)
    pad = 2
    x = rng.random((4,) + lead + (6, 5, 3)).astype(np.float32)
    off = rng.integers(-pad, pad + 1, (4, 2)).astype(np.int32)
    got = np.asarray(shift_images(jnp.asarray(x), jnp.asarray(off), pad))
    np.testing.assert_allclose(got, _np_shift(x, off, pad), atol=0)


def test_shift_zero_offset_is_identity():
    x = jnp.asarray(np.random.default_rng(1).random((2, 5, 5, 3)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(shift_images(x, jnp.zeros((2, 2), jnp.int32), 3)), np.asarray(x))


CFG = get_config("tiny", image_size=16, patch_size=8, history_len=2, chunk_len=2)


def _batch(b=16):
    return synthetic_batch(CFG, jax.random.key(0), b)


def test_all_off_is_identity():
    batch = _batch()
    assert augment_batch(batch, jax.random.key(1)) is batch


def test_shift_keeps_rgb_events_and_target_aligned():
    batch = _batch(8)
    # make every map the same image so alignment shows as equality after the shift
    img = batch.rgb
    batch = batch.replace(events=jnp.broadcast_to(img[:, None], batch.events.shape),
                          future_prei=jnp.broadcast_to(img[:, None], batch.future_prei.shape))
    out = augment_batch(batch, jax.random.key(2), shift_px=3)
    assert not np.array_equal(np.asarray(out.rgb), np.asarray(batch.rgb))
    for t in range(out.events.shape[1]):
        np.testing.assert_array_equal(np.asarray(out.events[:, t]), np.asarray(out.rgb))
    np.testing.assert_array_equal(np.asarray(out.future_prei[:, 0]), np.asarray(out.rgb))
    np.testing.assert_array_equal(np.asarray(out.proprio), np.asarray(batch.proprio))


def test_wrist_events_share_the_wrist_shift():
    """events_view='wrist' (the event camera on the wrist): the events and the future-PREI target move with
    the wrist view, the agentview keeps its own offset; the agentview setting is unchanged."""
    batch = _batch(8)
    img = batch.rgb
    wrist = img[::-1]  # another image per sample
    batch = batch.replace(wrist=wrist, events=jnp.broadcast_to(wrist[:, None], batch.events.shape),
                          future_prei=jnp.broadcast_to(wrist[:, None], batch.future_prei.shape))
    out = augment_batch(batch, jax.random.key(2), shift_px=3, events_view="wrist")
    for t in range(out.events.shape[1]):
        np.testing.assert_array_equal(np.asarray(out.events[:, t]), np.asarray(out.wrist))
    np.testing.assert_array_equal(np.asarray(out.future_prei[:, -1]), np.asarray(out.wrist))
    same = augment_batch(batch, jax.random.key(2), shift_px=3)  # the default: the rgb / wrist draws are the same
    np.testing.assert_array_equal(np.asarray(same.rgb), np.asarray(out.rgb))
    np.testing.assert_array_equal(np.asarray(same.wrist), np.asarray(out.wrist))
    assert not np.array_equal(np.asarray(same.events), np.asarray(out.events))
    with pytest.raises(ValueError, match="events_view"):
        augment_batch(batch, jax.random.key(2), shift_px=3, events_view="ceiling")


def test_low_light_prob_one_darkens_every_sample_with_a_dark_level():
    batch = _batch(12).replace(rgb=jnp.full((12, 16, 16, 3), 0.5, jnp.float32))
    out = augment_batch(batch, jax.random.key(3), low_light_prob=1.0)
    means = np.asarray(out.rgb).mean(axis=(1, 2, 3))
    # every dark level attenuates mid-grey well below 0.5 (Table 5 exposures)
    assert np.all(means < 0.45), means
    assert np.all(np.asarray(out.rgb) >= 0) and np.all(np.asarray(out.rgb) <= 1)
    np.testing.assert_array_equal(np.asarray(out.events), np.asarray(batch.events))  # events untouched


def test_low_light_uses_each_dark_level_and_prob_zero_keeps_clean():
    assert DARK_LEVELS == tuple(degrade.LEVEL_NAMES[1:])
    batch = _batch(64).replace(rgb=jnp.full((64, 16, 16, 3), 0.5, jnp.float32))
    out = augment_batch(batch, jax.random.key(4), low_light_prob=0.5)
    means = np.asarray(out.rgb).mean(axis=(1, 2, 3))
    clean = np.isclose(means, 0.5)
    assert 16 <= clean.sum() <= 48  # ~half the samples stay clean
    lv_means = sorted(set(np.round(means[~clean], 1)))
    assert len(lv_means) >= 2  # several dark levels are drawn


def test_event_dropout_zeroes_whole_histories():
    batch = _batch(64)
    out = augment_batch(batch, jax.random.key(5), event_dropout=0.5)
    ev = np.asarray(out.events).reshape(64, -1)
    zero = ~ev.any(axis=1)
    assert 16 <= zero.sum() <= 48
    np.testing.assert_array_equal(ev[~zero], np.asarray(batch.events).reshape(64, -1)[~zero])
    np.testing.assert_array_equal(np.asarray(out.future_prei), np.asarray(batch.future_prei))


def test_augment_is_deterministic_in_the_key():
    batch = _batch(8)
    kw = dict(shift_px=2, low_light_prob=0.5, event_dropout=0.3)
    a = augment_batch(batch, jax.random.key(6), **kw)
    b = jax.jit(lambda bb, k: augment_batch(bb, k, **kw))(batch, jax.random.key(6))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-6)


@pytest.mark.parametrize("field,value", [("shift_px", -1), ("low_light_prob", 1.5), ("event_dropout", -0.1),
                                         ("low_light_prob", True), ("event_path_dropout", 1.5)])
def test_train_config_rejects_bad_augmentation(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


def test_event_path_dropout_is_recorded_only_when_set():
    """A field added after runs were recorded: absent from to_dict at 0 (earlier stage ids still match)."""
    assert "event_path_dropout" not in TrainConfig().to_dict()
    d = TrainConfig(event_path_dropout=0.25).to_dict()
    assert d["event_path_dropout"] == 0.25 and TrainConfig.from_dict(d) == TrainConfig(event_path_dropout=0.25)


def _model_with_live_interface(cfg, seed: int):
    """A tiny model whose event interface has random weights (at its init the routed residual is ~0 and events
    on / off would not differ)."""
    from flax import nnx

    from eventvla_jax.model import EventVLAPolicy

    model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
    st = nnx.state(model, nnx.All(nnx.Param, nnx.PathContains("interface")))
    rng = np.random.default_rng(seed)
    nnx.update(model, jax.tree.map(lambda x: jnp.asarray(0.5 * rng.normal(size=x.shape), x.dtype), st))
    return model


def _path_dropout_losses(cfg, seed: int, p: float):
    """(loss with events, loss without, stage-3 loss at event_path_dropout=p) of
    :func:`_model_with_live_interface`."""
    from eventvla_jax.train import compute_loss
    from eventvla_jax.train.stages import policy_loss

    model = _model_with_live_interface(cfg, seed)
    batch = synthetic_batch(cfg, jax.random.key(1), 4)
    step, key = jnp.int32(200), jax.random.key(2)
    on = float(compute_loss(model, batch, step, cfg, use_events=True)[0])
    off = float(compute_loss(model, batch, step, cfg, use_events=False)[0])
    got = float(policy_loss(cfg, use_events=True, tcfg=TrainConfig(event_path_dropout=p))(model, batch, step, key)[0])
    return on, off, got


def test_event_path_dropout_one_trains_the_no_event_model():
    """Stage 3's loss with event_path_dropout=1 is the loss of the use_events=False forward; with 0 the usual one."""
    cfg = get_config("tiny")
    for p, pick in ((1.0, 1), (0.0, 0)):
        on, off, got = _path_dropout_losses(cfg, 3, p)
        assert abs(on - off) > 1e-4
        np.testing.assert_allclose(got, (on, off)[pick], rtol=1e-5)


def test_event_path_dropout_leaves_the_events_only_control_alone():
    """A blind policy (the events-only control) sees only its events: pathway dropout is not applied to it."""
    on, off, got = _path_dropout_losses(get_config("tiny").replace(blind=True), 4, 1.0)
    assert abs(on - off) > 1e-4
    np.testing.assert_allclose(got, on, rtol=1e-5)


# ---------------------------------------------------------------------------------------------- image dropout
def test_drop_images_zeroes_the_chosen_samples_rgb_only():
    """drop_images: the dropped samples' agentview and wrist RGB are zeros, everything else (the other samples,
    events, proprio, targets) is untouched; p = 0 drops nothing, p = 1 every sample."""
    from eventvla_jax.train.augment import drop_images

    cfg = CFG.replace(use_wrist=True)
    batch = synthetic_batch(cfg, jax.random.key(3), 16)
    out, dropped = drop_images(batch, jax.random.key(4), 0.5)
    d = np.asarray(dropped)
    assert d.shape == (16,) and 0 < d.sum() < 16
    for f in ("rgb", "wrist"):
        got, ref = np.asarray(getattr(out, f), np.float64), np.asarray(getattr(batch, f), np.float64)
        assert (got[d] == 0).all() and np.array_equal(got[~d], ref[~d]) and np.abs(ref[d]).sum() > 0
    for f in ("events", "proprio", "actions", "future_prei"):
        np.testing.assert_array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(batch, f)))
    assert not np.asarray(drop_images(batch, jax.random.key(4), 0.0)[1]).any()
    assert np.asarray(drop_images(batch, jax.random.key(4), 1.0)[1]).all()
    with pytest.raises(ValueError, match="probability"):
        drop_images(batch, jax.random.key(4), 1.5)


def test_image_dropout_config_is_checked_and_recorded_only_when_set():
    with pytest.raises(ValueError, match="image_dropout"):
        TrainConfig(image_dropout=-0.1)
    assert "image_dropout" not in TrainConfig().to_dict()  # earlier stage ids still match
    assert TrainConfig.from_dict(TrainConfig(image_dropout=0.25).to_dict()) == TrainConfig(image_dropout=0.25)


def test_image_dropout_one_trains_the_event_policy_on_blank_images_with_its_events():
    """Stage 3's loss at image_dropout=1 is the loss of the batch with zeroed RGB and the event pathway on --
    even at event_path_dropout=1 (an image-dropped sample keeps its events); RGB only ignores it."""
    from eventvla_jax.train import compute_loss
    from eventvla_jax.train.augment import drop_images
    from eventvla_jax.train.stages import policy_loss

    from flax import nnx

    from eventvla_jax.model import EventVLAPolicy

    cfg = get_config("tiny")
    model = _model_with_live_interface(cfg, 5)
    batch = synthetic_batch(cfg, jax.random.key(1), 4)
    step, key = jnp.int32(200), jax.random.key(2)
    blank = drop_images(batch, key, 1.0)[0]
    want = float(compute_loss(model, blank, step, cfg, use_events=True)[0])
    want_off = float(compute_loss(model, blank, step, cfg, use_events=False)[0])
    assert abs(want - want_off) > 1e-4 and abs(want - float(compute_loss(model, batch, step, cfg)[0])) > 1e-4
    for tc in (TrainConfig(image_dropout=1.0), TrainConfig(image_dropout=1.0, event_path_dropout=1.0)):
        got = float(policy_loss(cfg, use_events=True, tcfg=tc)(model, batch, step, key)[0])
        np.testing.assert_allclose(got, want, rtol=1e-5)
    rgb = cfg.replace(fusion="none", aux="none")
    m2 = EventVLAPolicy(rgb, rngs=nnx.Rngs(0))
    plain = float(compute_loss(m2, batch, step, rgb, use_events=True)[0])
    got = float(policy_loss(rgb, use_events=True, tcfg=TrainConfig(image_dropout=1.0))(m2, batch, step, key)[0])
    np.testing.assert_allclose(got, plain, rtol=1e-5)


# ------------------------------------------------------------------------ event-path dropout on clean samples only
def test_low_light_mask_is_the_augmentations_own_draw():
    """low_light_mask(key, B, p) marks exactly the samples augment_batch darkens with that key and p."""
    from eventvla_jax.train.augment import low_light_mask

    batch = _batch(64).replace(rgb=jnp.full((64, 16, 16, 3), 0.5, jnp.float32))
    for seed, p in ((7, 0.5), (8, 0.3)):
        out = augment_batch(batch, jax.random.key(seed), low_light_prob=p, shift_px=1, event_dropout=0.2)
        dark = ~np.isclose(np.asarray(out.rgb).mean(axis=(1, 2, 3)), 0.5)
        mask = np.asarray(low_light_mask(jax.random.key(seed), 64, p))
        assert 0 < dark.sum() < 64 and np.array_equal(mask, dark)
    assert not np.asarray(low_light_mask(jax.random.key(7), 5, 0.0)).any()


def test_clean_only_path_dropout_keeps_the_events_of_every_dark_sample():
    """At low_light_prob=1 every sample is dark: with event_path_dropout=1 the stage-3 loss is the events-off loss
    of the darkened batch, but with event_path_dropout_clean_only it is the events-on one (no sample dropped)."""
    from eventvla_jax.train import compute_loss
    from eventvla_jax.train.stages import policy_loss

    cfg = get_config("tiny")
    model = _model_with_live_interface(cfg, 6)
    batch = synthetic_batch(cfg, jax.random.key(1), 4)
    step, key = jnp.int32(200), jax.random.key(2)
    dark = augment_batch(batch, jax.random.fold_in(key, 0xA06), low_light_prob=1.0, events_view=cfg.event_camera)
    on = float(compute_loss(model, dark, step, cfg, use_events=True)[0])
    off = float(compute_loss(model, dark, step, cfg, use_events=False)[0])
    assert abs(on - off) > 1e-4
    for clean_only, want in ((False, off), (True, on)):
        tc = TrainConfig(low_light_prob=1.0, event_path_dropout=1.0, event_path_dropout_clean_only=clean_only)
        got = float(policy_loss(cfg, use_events=True, tcfg=tc)(model, batch, step, key)[0])
        np.testing.assert_allclose(got, want, rtol=1e-5)


def test_clean_only_path_dropout_config_is_checked_and_recorded_only_when_set():
    with pytest.raises(ValueError, match="needs event_path_dropout"):
        TrainConfig(event_path_dropout_clean_only=True)
    with pytest.raises(ValueError, match="true or false"):
        TrainConfig(event_path_dropout=0.3, event_path_dropout_clean_only=1)
    assert "event_path_dropout_clean_only" not in TrainConfig(event_path_dropout=0.3).to_dict()
    tc = TrainConfig(event_path_dropout=0.3, event_path_dropout_clean_only=True)
    assert TrainConfig.from_dict(tc.to_dict()) == tc
