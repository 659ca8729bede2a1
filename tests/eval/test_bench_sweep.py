"""experiments/bench_sweep.py's resume path: suites already in ``--json`` (same settings and
device) are kept and not rerun, other settings / a corrupt file / ``--resume`` without ``--json``
stop before anything compiles.  (The sweep itself is the rollout + ``sweep.run_suite``, tested in
test_rollout.py / test_precompile.py; here nothing is compiled.)"""
import argparse
import json

import jax
import pytest

import configs
from eventvla_jax.model import get_config
from tests._scripts import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_sweep")


ARGS = ["--config", "tiny", "--levels", "clean", "ll_dark", "--trials", "2", "--max-steps", "12"]


def _settings(**kw):
    s = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "config": "tiny", "checkpoint": None, "levels": ["clean", "ll_dark"],
         "trials": 2, "batch": None, "max_steps": 12, "seed": 0, "collisions": "coarse", "split": True}
    s.update(kw)
    return s


ROW = {"suite": "object", "episodes": 40, "envs_per_call": 40, "compile_s": 9.0, "run_s": 2.0, "episodes_s": 20.0,
       "control_steps_s": 240.0, "successes": 0, "compile_wall_s": 9.0, "compile_threads": 4, "call": 1}


def test_resume_keeps_finished_suites_without_compiling(bench, tmp_path, capsys):
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps({"settings": _settings(), "rows": [ROW]}))
    out = bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume"])
    assert out["rows"] == [ROW]
    text = capsys.readouterr().out
    assert "object already measured" in text and "| object | 40 |" in text and "compiled" not in text
    assert json.loads(p.read_text())["rows"] == [ROW]


def test_resume_refuses_other_settings_and_bad_files(bench, tmp_path):
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps({"settings": _settings(collisions="full"), "rows": [ROW]}))
    with pytest.raises(SystemExit, match="other settings.*collisions"):
        bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume"])
    # a shared-scene sweep (written with --no-split) is another experiment than the default split one
    p.write_text(json.dumps({"settings": _settings(split=False), "rows": [ROW]}))
    with pytest.raises(SystemExit, match=r"other settings.*'split': \(False, True\)"):
        bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume"])
    assert bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume", "--no-split"])["rows"] == [ROW]
    p.write_text("{not json")
    with pytest.raises(SystemExit, match="not a bench_sweep result file"):
        bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume"])
    assert p.read_text() == "{not json"  # nothing overwritten
    with pytest.raises(SystemExit, match="--resume needs --json"):
        bench.main(ARGS + ["--suites", "object", "--resume"])
    with pytest.raises(ValueError, match="unknown suite|valid"):
        bench.main(ARGS + ["--suites", "kitchen"])


def test_level_groups_resume_per_level_and_refuse_uneven_splits(bench, tmp_path, capsys):
    units = bench._todo_units(["object", "long"], ["clean", "ll_mild", "ll_dark", "ll_severe"], 2,
                              [{"suite": "object", "levels": ["clean", "ll_mild"]}])
    assert units == {("object", None): [["ll_dark", "ll_severe"]],
                     ("long", None): [["clean", "ll_mild"], ["ll_dark", "ll_severe"]]}
    # a row without "levels" (written before level groups) covers all of the sweep's levels
    assert bench._todo_units(["object"], ["clean", "ll_dark"], 1, [{"suite": "object"}]) == {("object", None): []}
    # a split sweep: one unit per task group, rows count for their own group only
    units = bench._todo_units(["long"], ["clean", "ll_dark"], 2,
                              [{"suite": "long", "tasks": [0, 1, 7], "levels": ["clean", "ll_dark"]}],
                              {"long": [(0, 1, 7), (2, 3, 5, 8)]})
    assert units == {("long", (0, 1, 7)): [], ("long", (2, 3, 5, 8)): [["clean", "ll_dark"]]}
    with pytest.raises(SystemExit, match="3 level.*cannot be split.*--levels-per-call 2"):
        bench._todo_units(["object"], ["clean", "ll_mild", "ll_dark", "ll_severe"], 2,
                          [{"suite": "object", "levels": ["clean"]}])
    # both levels of object measured one per call: nothing left, nothing compiled, one row per level
    p = tmp_path / "sweep.json"
    rows = [dict(ROW, levels=["clean"], episodes=20), dict(ROW, levels=["ll_dark"], episodes=20, call=2)]
    p.write_text(json.dumps({"settings": _settings(), "rows": rows}))
    out = bench.main(ARGS + ["--suites", "object", "--levels-per-call", "1", "--json", str(p), "--resume"])
    assert out["rows"] == rows
    text = capsys.readouterr().out
    assert "| object (clean) | 20 |" in text and "| object (ll_dark) | 20 |" in text and "compiled" not in text
    for bad in (["--levels-per-call", "3"], ["--levels-per-call", "0"], ["--levels", "clean", "clean"]):
        with pytest.raises(SystemExit, match="levels-per-call|twice"):
            bench.main(ARGS + ["--suites", "object"] + bad)


def test_config_names_an_experiment_preset_and_set_changes_its_policy(bench, tmp_path):
    """``--config`` is an experiment preset (``paper``: the base policy); ``--set policy.FIELD=VALUE`` reaches the
    policy, a bad preset / field stops before anything is built, and a resumed file must have the same items."""
    ns = lambda config, *sets: argparse.Namespace(config=config, sets=list(sets))  # noqa: E731
    assert bench.policy_config(ns("tiny")) == get_config("tiny") and bench.policy_config(ns("paper")) == get_config("base")
    assert bench.policy_config(ns("tiny", "policy.lora_rank=2", "policy.use_wrist=true")) == (
        configs.get("tiny").policy.replace(lora_rank=2, use_wrist=True))
    with pytest.raises(SystemExit, match=r"--config / --set: unknown experiment config 'base'; valid experiment "
                                         r"configs are \['paper', 'small', 'tiny'\]"):
        bench.main(["--config", "base", "--suites", "object"])
    with pytest.raises(SystemExit, match=r"unknown PolicyConfig fields \['bogus'\]; valid fields are \['action_dim'"):
        bench.main(ARGS + ["--suites", "object", "--set", "policy.bogus=1"])
    with pytest.raises(SystemExit, match=r"unknown section 'run'; valid sections are \['policy'"):
        bench.main(ARGS + ["--suites", "object", "--set", "run.trials=3"])
    with pytest.raises(SystemExit, match="with --checkpoint the policy is the checkpoint's"):
        bench.main(ARGS + ["--suites", "object", "--checkpoint", str(tmp_path), "--set", "policy.lora_rank=2"])
    # the items are part of the settings: a file measured with them resumes only with them
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps({"settings": _settings(sets=["policy.lora_rank=2"]), "rows": [ROW]}))
    out = bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume", "--set", "policy.lora_rank=2"])
    assert out["rows"] == [ROW] and out["settings"]["sets"] == ["policy.lora_rank=2"]
    with pytest.raises(SystemExit, match=r"other settings.*'sets': \(\['policy.lora_rank=2'\], None\)"):
        bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume"])
    p.write_text(json.dumps({"settings": _settings(), "rows": [ROW]}))
    with pytest.raises(SystemExit, match=r"other settings.*'sets': \(None, \['policy.lora_rank=4'\]\)"):
        bench.main(ARGS + ["--suites", "object", "--json", str(p), "--resume", "--set", "policy.lora_rank=4"])
