"""experiments/bench_model.py without timing anything: ``--sizes`` / ``--latency-size`` name experiment presets
(``paper``: the base policy), ``--set policy.FIELD=VALUE`` reaches every preset's policy, the timed variants apply
on top as ``get_config`` applies them, and a bad preset or field stops before anything compiles."""
import re

import pytest

from eventvla_jax.model import get_config
from tests._scripts import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_model")


def test_presets_and_sets_give_the_policies(bench):
    assert bench.policy_configs(["small", "paper", "small"]) == {"small": get_config("small"),
                                                                "paper": get_config("base")}
    got = bench.policy_configs(["tiny"], ["policy.lora_rank=2", "policy.use_wrist=true"])
    assert got == {"tiny": get_config("tiny", lora_rank=2, use_wrist=True)}
    with pytest.raises(ValueError, match=r"unknown experiment config 'base'; valid experiment configs are"):
        bench.policy_configs(["base"])


@pytest.mark.parametrize("name,size", [("tiny", "tiny"), ("small", "small"), ("paper", "base")])
def test_latency_variants_are_get_configs(bench, name, size):
    policy = bench.policy_configs([name])[name]
    for fusion, queries in bench.LATENCY_VARIANTS:  # fusion none implies aux none, as get_config does
        assert bench.latency_config(policy, fusion, queries, "bfloat16") == get_config(
            size, fusion=fusion, queries=queries, dtype="bfloat16")


@pytest.mark.parametrize("argv,match", [
    (["--sizes", "small", "base"], r"unknown experiment config 'base'; valid experiment configs are \['paper'"),
    (["--sizes", "tiny", "--latency-size", "huge"], "unknown experiment config 'huge'"),
    (["--sizes", "tiny", "--set", "policy.bogus=1"], r"unknown PolicyConfig fields \['bogus'\]; valid fields are"),
    (["--sizes", "tiny", "--set", "run.trials=1"], r"unknown section 'run'; valid sections are \['policy'"),
])
def test_bad_preset_or_set_stops_before_compiling(bench, monkeypatch, capsys, argv, match):
    monkeypatch.setattr(bench, "matmul_ceiling", lambda *a, **k: pytest.fail("compiled despite bad arguments"))
    with pytest.raises(SystemExit) as e:
        bench.main(argv)
    assert e.value.code == 2
    assert re.search(match, capsys.readouterr().err)
