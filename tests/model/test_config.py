"""PolicyConfig / get_config validation and the parameter budget of the named sizes."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import pytest
from flax import nnx

from eventvla_jax.model import (AUX_MODES, EVENT_REPRS, FUSIONS, QUERIES, PolicyConfig, get_config, param_count,
                                trainable_filter)

from .common import TINY, model_for


def test_named_sizes_and_overrides():
    cfg = get_config("tiny", fusion="adapter", lora_rank=0)
    assert cfg.fusion == "adapter" and cfg.lora_rank == 0 and cfg.width == 64
    assert get_config("small").width > cfg.width
    assert hash(cfg) == hash(get_config("tiny", fusion="adapter", lora_rank=0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.width = 3
    assert PolicyConfig.from_json(cfg.to_json()) == cfg
    assert cfg.replace(aux="none").aux == "none"


@pytest.mark.parametrize("field,valid", [("fusion", FUSIONS), ("queries", QUERIES), ("event_repr", EVENT_REPRS),
                                         ("aux", AUX_MODES)])
def test_unknown_axis_value_lists_valid_ones(field, valid):
    with pytest.raises(ValueError) as e:
        get_config("tiny", **{field: "bogus"})
    for v in valid:
        assert repr(v) in str(e.value)


def test_event_channels_follow_representation():
    assert [get_config("tiny", event_repr=r).event_channels for r in ("prei", "time_surface", "count")] == [3, 2, 2]


def test_fusion_none_implies_no_event_head():
    assert get_config("tiny", fusion="none").aux == "none"
    with pytest.raises(ValueError, match="aux must be 'none'"):
        get_config("tiny", fusion="none", aux="full")


@pytest.mark.parametrize("kw,msg", [
    (dict(image_size=30), "multiple of patch_size"),
    (dict(image_size=36, patch_size=12), "power of two"),
    (dict(width=66), "divide"),
    (dict(num_layers=0), "positive int"),
    (dict(n_action=0), "positive int"),
    (dict(lora_rank=-1), "non-negative"),
    (dict(dropout=1.0), "dropout"),
    (dict(dtype="int8"), "dtype"),
    (dict(dtype="notadtype"), "dtype"),
    (dict(queries="no_event", n_common=0), "event head needs"),
    (dict(widht=64), "unknown PolicyConfig fields"),
    (dict(lambda_evt=-1.0), "lambda_evt"),
])
def test_bad_values_raise(kw, msg):
    with pytest.raises(ValueError, match=msg):
        get_config("tiny", **kw)


def test_unknown_size_and_replace_field():
    with pytest.raises(ValueError, match="tiny"):
        get_config("huge")
    with pytest.raises(ValueError, match="unknown"):
        TINY.replace(nope=1)


def test_dtype_normalised_to_name():
    cfg = get_config("tiny", dtype=jnp.bfloat16)
    assert cfg.dtype == "bfloat16" and cfg.compute_dtype == jnp.bfloat16 and cfg.weight_dtype == jnp.float32


def test_param_count_matches_built_model():
    assert param_count(TINY) == param_count(model_for(TINY))


@pytest.mark.parametrize("name,target", [("small", 25e6), ("base", 100e6)])
def test_named_size_param_budget(name, target):
    cfg = get_config(name)
    n = param_count(cfg)  # nnx.eval_shape: nothing is allocated
    assert 0.8 * target <= n <= 1.2 * target, n
    # the trainable set of stage 3 is a minority of the model
    assert param_count(cfg, trainable_filter("train_eventvla")) < 0.5 * n
    # bf16 master weights would halve the memory, not change the count
    assert param_count(cfg.replace(param_dtype="bfloat16"), nnx.Param) == n


def test_blind_is_left_out_of_records_at_its_default():
    """A field added after checkpoints were written (``blind``) is absent from ``to_dict`` at its default, so
    earlier records (which lack it) still compare equal, and ``from_dict`` of such a record restores it."""
    from eventvla_jax.model import PolicyConfig

    d = PolicyConfig().to_dict()
    assert "blind" not in d
    assert PolicyConfig.from_dict(d) == PolicyConfig()
    on = PolicyConfig(blind=True)
    assert on.to_dict()["blind"] is True and PolicyConfig.from_dict(on.to_dict()) == on
    with pytest.raises(ValueError, match="blind"):
        PolicyConfig(blind=1)


def test_event_camera_is_left_out_of_records_at_its_default_and_needs_the_wrist_view():
    from eventvla_jax.model import PolicyConfig

    assert "event_camera" not in PolicyConfig().to_dict()  # earlier records (which lack it) still compare equal
    on = PolicyConfig(use_wrist=True, event_camera="wrist")
    assert on.to_dict()["event_camera"] == "wrist" and PolicyConfig.from_dict(on.to_dict()) == on
    with pytest.raises(ValueError, match="use_wrist=True"):
        PolicyConfig(event_camera="wrist")
    with pytest.raises(ValueError, match="event_camera"):
        PolicyConfig(use_wrist=True, event_camera="ceiling")
