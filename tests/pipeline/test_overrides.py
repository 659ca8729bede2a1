"""eventvla_jax.pipeline.overrides: ``apply_sets`` (any frozen dataclass config, dotted paths) and
``apply_experiment_overrides`` (an experiment preset's sections, no ``run``)."""
import dataclasses
import re

import pytest

import configs
from eventvla_jax.events import DVSConfig
from eventvla_jax.pipeline.overrides import apply_experiment_overrides, apply_sets
from eventvla_jax.sim.env import EnvConfig


@dataclasses.dataclass(frozen=True)
class Leaf:
    rate: float = 1.0
    names: tuple = ("a",)


@dataclasses.dataclass(frozen=True)
class Mid:
    leaf: Leaf = Leaf()
    width: int = 4


@dataclasses.dataclass(frozen=True)
class Top:
    mid: Mid = Mid()
    label: str = "x"


def test_apply_sets_nested_paths_any_depth():
    cfg = apply_sets(EnvConfig(), ["dvs.threshold_on=0.3", "layout_shift=0.05", "prei.window_us=20000"])
    assert cfg.dvs.threshold_on == 0.3 and cfg.layout_shift == 0.05 and cfg.prei.window_us == 20000
    assert cfg.dvs.threshold_off == EnvConfig().dvs.threshold_off  # the rest of the section is kept
    top = apply_sets(Top(), ["mid.leaf.rate=2.5", "mid.width=8", "label=y"])
    assert top == Top(mid=Mid(leaf=Leaf(rate=2.5), width=8), label="y")
    assert apply_sets(Top(), []) == Top()  # no items: unchanged
    # later items win, and each is applied to the result of the earlier ones
    assert apply_sets(Top(), ["mid.width=2", "mid.width=3"]).mid.width == 3


def test_apply_sets_json_values_tuples_and_string_fallback():
    cfg = apply_sets(DVSConfig(), ["luma_weights=[0.2, 0.7, 0.1]", "noise=false", "capacity=1024"])
    assert cfg.luma_weights == (0.2, 0.7, 0.1) and isinstance(cfg.luma_weights, tuple)
    assert cfg.noise is False and cfg.capacity == 1024
    assert apply_sets(Top(), ["mid.leaf.names=[\"b\", \"c\"]"]).mid.leaf.names == ("b", "c")
    # not JSON: taken as a string; JSON null -> None
    env = apply_sets(EnvConfig(), ["low_light=ll_dark"])
    assert env.low_light == "ll_dark"
    assert apply_sets(env, ["low_light=null"]).low_light is None
    assert apply_sets(Top(), ["label=hello world"]).label == "hello world"
    assert apply_sets(Top(), ["label=a=b"]).label == "a=b"  # split at the first '=' only
    # the config re-validates the value as usual
    with pytest.raises(ValueError, match="layout_shift"):
        apply_sets(EnvConfig(), ["layout_shift=5"])


def test_apply_sets_unknown_field_lists_the_valid_ones():
    valid = sorted(f.name for f in dataclasses.fields(EnvConfig))
    with pytest.raises(ValueError, match=re.escape(f"valid EnvConfig fields are {valid}")) as e:
        apply_sets(EnvConfig(), ["layout_shfit=0.05"])
    assert "--set layout_shfit: unknown field 'layout_shfit'" in str(e.value)
    dvs_valid = sorted(f.name for f in dataclasses.fields(DVSConfig))
    with pytest.raises(ValueError, match=re.escape(f"valid dvs fields are {dvs_valid}")):
        apply_sets(EnvConfig(), ["dvs.threshold=0.3"])
    with pytest.raises(ValueError, match=re.escape("valid mid.leaf fields are ['names', 'rate']")):
        apply_sets(Top(), ["mid.leaf.speed=1"])
    with pytest.raises(ValueError, match="valid Top fields are \\['label', 'mid'\\]"):
        apply_sets(Top(), ["bottom.width=1"])
    with pytest.raises(ValueError, match="mid.width is not a config section"):
        apply_sets(Top(), ["mid.width.x=1"])


@pytest.mark.parametrize("item", ["layout_shift", "=0.05", " =1", "", 3])
def test_apply_sets_malformed_item(item):
    with pytest.raises(ValueError, match="expected FIELD=VALUE or SECTION.FIELD=VALUE"):
        apply_sets(EnvConfig(), [item])


def test_apply_experiment_overrides_sections():
    exp = configs.get("tiny")
    assert apply_experiment_overrides(exp, []) is exp
    out = apply_experiment_overrides(exp, ["policy.lora_rank=2", "stages.batch_size=8", "train.lr=1e-4",
                                           "exp.distill_pairs=40"])
    assert out.policy == exp.policy.replace(lora_rank=2)
    assert (out.pretrain.batch_size, out.distill.batch_size, out.train.batch_size) == (8, 8, 8)
    assert out.train.lr == 1e-4 and out.pretrain.lr == exp.pretrain.lr and out.distill_pairs == 40
    assert exp.policy.lora_rank != 2  # the preset itself is untouched
    with pytest.raises(ValueError, match=r"--set policy.\{lora\}: unknown PolicyConfig fields \['lora'\]; valid fields "
                                         r"are \['action_dim'"):
        apply_experiment_overrides(exp, ["policy.lora=2"])
    with pytest.raises(ValueError, match=r"--set train.\{lr\}: "):
        apply_experiment_overrides(exp, ["train.lr=-1"])


def test_policy_fusion_none_implies_aux_none():
    """As get_config does: the RGB-only model has no event head, so --set policy.fusion=none alone is valid."""
    exp = configs.get("tiny")
    out = apply_experiment_overrides(exp, ["policy.fusion=none"])
    assert (out.policy.fusion, out.policy.aux) == ("none", "none")
    out = apply_experiment_overrides(exp, ["policy.fusion=none", "policy.aux=none"])
    assert (out.policy.fusion, out.policy.aux) == ("none", "none")
    with pytest.raises(ValueError, match=r"--set policy.\{aux,fusion\}: fusion='none'.*aux must be 'none'"):
        apply_experiment_overrides(exp, ["policy.fusion=none", "policy.aux=full"])  # an explicit aux is kept


def test_apply_experiment_overrides_rejects_run_items():
    sections = ["policy", "pretrain", "distill", "train", "stages", "exp"]
    with pytest.raises(ValueError, match=re.escape(f"unknown section 'run'; valid sections are {sections}")):
        apply_experiment_overrides(configs.get("tiny"), ["run.trials=3"])
    with pytest.raises(ValueError, match="expected SECTION.FIELD=VALUE"):
        apply_experiment_overrides(configs.get("tiny"), ["lora_rank=2"])  # no section
