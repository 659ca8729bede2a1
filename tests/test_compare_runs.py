"""experiments/compare_runs.py and eval.report.cross_run_paired: two runs' policies over the same episodes."""
import copy
import json

import numpy as np
import pytest

from eventvla_jax.eval import report as report_lib
from eventvla_jax.eval.stats import paired_difference
from tests._scripts import load_script

RUN = {"seed": 0, "suites": ["object"], "tasks": {"object": ["a", "b"]}, "layout_shift": 0.05, "wait_steps": 10,
       "max_steps": None, "trials": 5, "levels": ["clean", "ll_severe"]}


def _doc(clean_a, clean_b, dark_a, dark_b, method="Ours"):
    return {"run_config": dict(RUN), "git": {"commit": "abcdef1234567"},
            "episodes": {method: {"clean": {"object": {"a": clean_a, "b": clean_b}},
                                  "ll_severe": {"object": {"a": dark_a, "b": dark_b}}}}}


A = _doc("11011", "11111", "00100", "10010")
B = _doc("01011", "10111", "00000", "00010", method="RGB only")


def _bits(*s):
    return np.array([c == "1" for x in s for c in x])


def test_rows_equal_the_paired_difference_of_the_concatenated_episodes():
    rows = report_lib.cross_run_paired(A, "Ours", B, "RGB only", name_a="x", name_b="y")
    assert [(r["a"], r["level_a"], r["b"], r["level_b"]) for r in rows] == [
        ("x: Ours", "clean", "y: RGB only", "clean"), ("x: Ours", "ll_severe", "y: RGB only", "ll_severe")]
    ref = paired_difference(_bits("11011", "11111"), _bits("01011", "10111"))
    assert {k: rows[0][k] for k in ref} == ref and rows[0]["n"] == 10 and rows[0]["only_a"] == 2
    assert rows[1]["only_a"] == 2 and rows[1]["only_b"] == 0
    # more trials in one run: the shared (task, trial) episodes pair
    c = _doc("110111", "111110", "001000", "100100", method="RGB only")
    assert report_lib.cross_run_paired(A, "Ours", c, "RGB only")[0]["n"] == 10


def test_runs_of_other_episodes_or_without_outcomes_are_refused():
    for f, v in (("seed", 1), ("layout_shift", 0.0), ("tasks", {"object": ["a"]}), ("wait_steps", 0)):
        other = copy.deepcopy(B)
        other["run_config"][f] = v
        with pytest.raises(ValueError, match=f"run_config.{f}"):
            report_lib.cross_run_paired(A, "Ours", other, "RGB only")
    # the collision model: absent (reports made before coarse became the default) = "full"
    coarse, full = copy.deepcopy(A), copy.deepcopy(B)
    coarse["run_config"]["collisions"] = "coarse"
    full["run_config"].pop("collisions", None)
    with pytest.raises(ValueError, match=r"run_config.collisions is 'coarse' against 'full'"):
        report_lib.cross_run_paired(coarse, "Ours", full, "RGB only")
    full["run_config"]["collisions"] = "full"
    a_full = copy.deepcopy(A)
    a_full["run_config"].pop("collisions", None)
    assert report_lib.cross_run_paired(a_full, "Ours", full, "RGB only")
    old = {k: v for k, v in B.items() if k != "episodes"}
    with pytest.raises(ValueError, match="no per-episode outcomes"):
        report_lib.cross_run_paired(A, "Ours", old, "RGB only")
    with pytest.raises(ValueError, match="no episodes of method 'Blind'.*RGB only"):
        report_lib.cross_run_paired(A, "Ours", B, "Blind")
    clean_only = copy.deepcopy(B)
    clean_only["episodes"]["RGB only"] = {"ll_mild": clean_only["episodes"]["RGB only"]["clean"]}
    with pytest.raises(ValueError, match="share no evaluated level"):
        report_lib.cross_run_paired(A, "Ours", clean_only, "RGB only")
    # absent layout_shift is 0 (older reports)
    a0, b0 = copy.deepcopy(A), copy.deepcopy(B)
    a0["run_config"]["layout_shift"] = 0.0
    del b0["run_config"]["layout_shift"]
    assert report_lib.cross_run_paired(a0, "Ours", b0, "RGB only")


def test_cli_prints_the_table_writes_json_and_exits_clearly(tmp_path, capsys):
    m = load_script("compare_runs")
    pa, pb = tmp_path / "run_a.json", tmp_path / "run_b.json"
    pa.write_text(json.dumps(A))
    pb.write_text(json.dumps(B))
    rows = m.main([str(pa), "Ours", str(pb), "RGB only", "--json", str(tmp_path / "c.json")])
    out = capsys.readouterr().out
    assert "| run_a: Ours @ Clean | run_b: RGB only @ Clean | 10 |" in out and "McNemar" in out
    assert json.loads((tmp_path / "c.json").read_text())["rows"] == json.loads(json.dumps(rows))
    with pytest.raises(SystemExit, match="no such file"):
        m.main([str(tmp_path / "nope.json"), "Ours", str(pb), "RGB only"])
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SystemExit, match="not JSON"):
        m.main([str(tmp_path / "bad.json"), "Ours", str(pb), "RGB only"])
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(SystemExit, match="not a run report"):
        m.main([str(tmp_path / "list.json"), "Ours", str(pb), "RGB only"])
    with pytest.raises(SystemExit, match="no episodes of method"):
        m.main([str(pa), "Nope", str(pb), "RGB only"])
