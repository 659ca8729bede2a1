"""experiments/bench_breakdown.py: bad arguments stop before anything compiles; a tiny CPU run
(spatial, 2 envs x 2 levels, 2 steps, 16 px, tiny policy) prints a table with every component row,
a positive whole-rollout time and finite, non-negative component times."""
import json
import math

import pytest

from eventvla_jax.model import get_config
from tests._scripts import load_script

SMALL = ["--config", "tiny", "--suites", "spatial", "--envs", "2", "--levels", "clean", "ll_severe", "--steps", "2",
         "--image-size", "16", "--repeats", "1"]


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_breakdown")


def _swap(args, flag, *values):
    i = args.index(flag)
    j = i + 1
    while j < len(args) and not args[j].startswith("--"):
        j += 1
    return args[:i] + [flag, *values] + args[j:]


@pytest.mark.parametrize("flag,values,match", [
    ("--suites", ["kitchen"], r"unknown suite.*kitchen.*valid: \['spatial', 'object', 'goal', 'long'\]"),
    ("--levels", ["clean", "pitch_black"], r"unknown level.*pitch_black.*valid: \['clean'"),
    ("--envs", ["0"], "--envs must be a positive int"),
    ("--steps", ["-3"], "--steps must be a positive int"),
    ("--repeats", ["0"], "--repeats must be a positive int"),
    ("--steps", ["100000"], "exceeds suite spatial's episode horizon"),
    ("--image-size", ["8"], "image_size"),
    ("--levels", ["clean", "clean"], "names one twice"),
    ("--collisions", ["fine"], r"unknown collision model.*fine.*valid: \['coarse', 'full'\]"),
    ("--collisions", ["coarse", "coarse"], "names one twice"),
])
def test_bad_arguments_stop_before_compiling(bench, monkeypatch, flag, values, match):
    def boom(*a, **k):
        raise AssertionError("compiled / built an env despite bad arguments")

    monkeypatch.setattr(bench, "breakdown_suite", boom)
    args = _swap(SMALL, flag, *values) if flag in SMALL else SMALL + [flag, *values]
    with pytest.raises(SystemExit, match=match):
        bench.main(args)


def test_each_collision_model_is_measured_and_set_side_by_side(bench, monkeypatch, capsys):
    seen = []

    def fake(suite, group, model, tok, a, collisions="coarse"):
        seen.append(collisions)
        ms = {"full": 400.0, "coarse": 160.0}[collisions]
        meta = {"suite": suite, "collisions": collisions, "tasks": None, "B": 4, "replan": 8, "n_substeps": 10,
                "frames_per_step": 5}
        rows = [dict(meta, component=k, label=lab, ms_per_step=1.0, compile_s=0.1, ms_per_call=None, calls=None)
                for k, lab in bench.COMPONENTS]
        rows[0]["ms_per_step"] = ms
        rows += [dict(meta, component=k, label=lab, ms_per_step=ms + 40.0, compile_s=0.1, ms_per_call=None,
                      calls=None) for k, lab in bench.WHOLE]
        return rows

    monkeypatch.setattr(bench, "breakdown_suite", fake)
    out = bench.main(SMALL + ["--collisions", "full", "coarse"])
    text = capsys.readouterr().out
    assert seen == ["full", "coarse"] and out["settings"]["collisions"] == ["full", "coarse"]
    assert "### spatial, coarse collisions" in text and "### collision models side by side" in text
    assert "| spatial | full | 400.000 | 1.00x | 440.000 | 1.00x |" in text
    assert "| spatial | coarse | 160.000 | 2.50x | 200.000 | 2.20x |" in text


def test_group_index_out_of_range(bench, monkeypatch):
    monkeypatch.setattr(bench, "breakdown_suite", lambda *a, **k: pytest.fail("ran despite bad arguments"))
    with pytest.raises(SystemExit, match="suite spatial has 1 scene group"):
        bench.main(SMALL + ["--group-index", "1"])


def test_config_is_an_experiment_preset_and_set_reaches_its_policy(bench, monkeypatch):
    monkeypatch.setattr(bench, "breakdown_suite", lambda *a, **k: pytest.fail("ran despite bad arguments"))
    assert bench.parse_args(_swap(SMALL, "--config", "paper")).policy_cfg == get_config("base", image_size=16)
    a = bench.parse_args(SMALL + ["--set", "policy.use_wrist=true", "--set", "policy.image_size=64"])
    assert a.policy_cfg == get_config("tiny", use_wrist=True, image_size=16)  # --image-size applies on top
    for args, match in [(_swap(SMALL, "--config", "base"), r"unknown experiment config 'base'; valid experiment "
                                                           r"configs are \['paper', 'small', 'tiny'\]"),
                        (SMALL + ["--set", "policy.bogus=1"],
                         r"--set: --set policy.\{bogus\}: unknown PolicyConfig fields \['bogus'\]; valid fields are "
                         r"\['action_dim'"),
                        (SMALL + ["--set", "train.lr"], "expected SECTION.FIELD=VALUE")]:
        with pytest.raises(SystemExit, match=match):
            bench.main(args)


@pytest.mark.slow
def test_tiny_cpu_breakdown(bench, tmp_path, capsys):
    out = bench.main(SMALL + ["--json", str(tmp_path / "bd.json")])
    text = capsys.readouterr().out
    for _, label in bench.COMPONENTS + bench.WHOLE:
        assert f"| {label}" in text, label
    assert f"| **{bench.SUM_LABEL}** |" in text and f"| {bench.OTHER_LABEL} |" in text
    assert "| 3. wrist render | — | — | — |" in text  # the tiny policy does not use the wrist
    assert "B = 2 envs x 2 levels = 4" in text and "spatial, coarse collisions — its shared scene" in text
    rows = {r["component"]: r for r in out["rows"]}
    assert set(rows) == {k for k, _ in bench.COMPONENTS + bench.WHOLE}
    assert rows["rollout"]["ms_per_step"] > 0 and rows["rollout"]["calls"] == 1
    for k, r in rows.items():
        if k == "wrist":
            assert r["ms_per_step"] is None
            continue
        assert math.isfinite(r["ms_per_step"]) and r["ms_per_step"] >= 0, k
        assert math.isfinite(r["compile_s"]) and r["compile_s"] > 0, k
    assert rows["policy"]["ms_per_call"] == pytest.approx(rows["policy"]["ms_per_step"] * 2)
    assert json.loads((tmp_path / "bd.json").read_text())["rows"] == out["rows"]
