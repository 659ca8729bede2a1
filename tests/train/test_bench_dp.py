"""experiments/bench_dp.py: data-parallel scaling script (issue: multi-GPU training run).

The happy path needs several devices, so it runs in a subprocess with 8 fake CPU devices
(``XLA_FLAGS`` must be set before jax is imported)."""
import argparse
import json
import os
import pathlib
import subprocess
import sys

import pytest

from eventvla_jax.model import get_config
from tests._scripts import load_script

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "bench_dp.py"


def _module():
    return load_script("bench_dp")


def _run(args, timeout=600):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8", JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_bad_arguments_fail_before_compiling():
    mod = _module()
    for argv, match in [(["--config", "huge"], "unknown --config"), (["--steps", "3", "--warmup", "3"], "--steps"),
                        (["--warmup", "0"], "--steps"), (["--devices", "0"], "--devices"),
                        (["--devices", "64"], "fits")]:
        with pytest.raises(ValueError, match=match):
            mod.main(argv)
    proc = _run(["--config", "tiny", "--global-batch", "6", "--devices", "1", "4", "--steps", "2", "--warmup", "1"],
                timeout=120)
    assert proc.returncode != 0 and "not divisible by device count(s) [4]" in proc.stderr


def test_config_is_an_experiment_preset_and_set_reaches_its_policy(monkeypatch):
    mod = _module()
    ns = lambda config, *sets: argparse.Namespace(config=config, sets=list(sets))  # noqa: E731
    assert mod.policy_config(ns("small")) == get_config("small") and mod.policy_config(ns("paper")) == get_config("base")
    assert mod.policy_config(ns("tiny", "policy.lora_rank=2")) == get_config("tiny", lora_rank=2)
    monkeypatch.setattr(mod, "run_on", lambda *a, **k: pytest.fail("ran despite bad arguments"))
    for argv, match in [(["--config", "base"], r"unknown --config 'base'; expected one of \['paper', 'small', 'tiny'\]"),
                        (["--set", "policy.bogus=1"], r"unknown PolicyConfig fields \['bogus'\]; valid fields are"),
                        (["--set", "run.trials=1"], r"unknown section 'run'; valid sections are \['policy'")]:
        with pytest.raises(ValueError, match=match):
            mod.main(argv)


def test_compare_against_a_numpy_reference():
    mod = _module()
    rows = [{"devices": 1, "samples_s": 100.0, "losses": [2.0, 1.5]},
            {"devices": 4, "samples_s": 300.0, "losses": [2.0, 1.5 + 3e-6]}]
    mod.compare(rows)
    assert rows[0]["efficiency"] == 1.0 and rows[1]["efficiency"] == pytest.approx(0.75)
    assert rows[1]["max_abs_loss_diff"] == pytest.approx(3e-6) and rows[1]["max_rel_loss_diff"] == pytest.approx(2e-6)


@pytest.mark.slow
def test_sharded_runs_agree_with_one_device(tmp_path):
    out = tmp_path / "dp.json"
    proc = _run(["--config", "tiny", "--global-batch", "8", "--devices", "1", "8", "--steps", "3", "--warmup", "1",
                 "--dtype", "float32", "--json", str(out)])
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["visible"] == 8 and [r["devices"] for r in doc["rows"]] == [1, 8]
    one, eight = doc["rows"]
    assert eight["per_device_batch"] == 1 and len(eight["losses"]) == 3
    assert eight["max_rel_loss_diff"] < 1e-5 and one["max_abs_loss_diff"] == 0.0
    assert len(set(one["losses"])) == 3  # the optimiser moves: not a constant curve
    assert "| 8 | 1 |" in proc.stdout
