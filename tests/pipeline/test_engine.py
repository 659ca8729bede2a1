"""eventvla_jax.pipeline.engine: the resumable-stage engine under a toy job (no JAX work)."""
import json
import os

import pytest

from eventvla_jax.pipeline.engine import DONE, START, Stage, StageJob, diff_keys, fmt_s


class ToyJob(StageJob):
    """a -> b -> c; each stage writes out.txt; ``fail`` names a stage that raises midway (after a partial file)."""

    tag = "toy"

    def __init__(self, out_dir, settings=None, fail=None, missing=()):
        self.out_dir, self.out = str(out_dir), open(os.devnull, "w")
        self.calls, self.fail, self.missing = [], fail, set(missing)
        st = settings or {}
        self.stages = [Stage(n, os.path.join(self.out_dir, n), deps, {"x": st.get(n, 1)},
                             lambda resume, n=n: self._body(n, resume))
                       for n, deps in (("a", ()), ("b", ("a",)), ("c", ("b",)))]

    def _body(self, name, resume):
        self.calls.append((name, resume))
        d = self.by_name[name].dir
        with open(os.path.join(d, "out.txt"), "a") as f:
            f.write("x")
        if name == self.fail:
            raise RuntimeError("cut")
        self.missing.discard(name)
        return {"line": f"{name} ok"}

    def outputs_missing(self, s):
        return s.name in self.missing


def acts(plan):
    return [(s.name, a) for s, a in plan]


def test_run_skip_force_and_stale_inputs(tmp_path):
    job = ToyJob(tmp_path)
    assert acts(job.plan()) == [("a", "run"), ("b", "run"), ("c", "run")]
    out = job.run()
    assert job.calls == [("a", False), ("b", False), ("c", False)] and out["c"] == {"line": "c ok"}
    rec = json.load(open(tmp_path / "b" / DONE))
    assert rec["inputs"] == {"a": json.load(open(tmp_path / "a" / DONE))["id"]} and rec["settings"] == {"x": 1}
    job = ToyJob(tmp_path)
    assert acts(job.plan()) == [("a", "skip"), ("b", "skip"), ("c", "skip")]
    job.run(force=["b"])  # b from scratch, c after it (its input changed); a untouched
    assert job.calls == [("b", False), ("c", False)]
    assert open(tmp_path / "b" / "out.txt").read() == "x"  # the folder was emptied first
    job = ToyJob(tmp_path)
    assert acts(job.plan(["a"], force=["a"])) == [("a", "force"), ("b", "skip"), ("c", "skip")]
    job.run(["a"], force=["a"])
    assert ToyJob(tmp_path).state(ToyJob(tmp_path).by_name["b"]) == "stale"  # a was redone after b
    job = ToyJob(tmp_path)
    assert acts(job.plan()) == [("a", "skip"), ("b", "redo"), ("c", "redo")]


def test_force_keeps_the_entries_a_stage_declares(tmp_path):
    """Stage.keep survives --force and a redo (the evaluation's self-validating units); the rest is removed;
    each stage records the job's code."""
    job = ToyJob(tmp_path)
    job.code = {"commit": "c" * 40, "dirty": False}
    job.run()
    assert json.load(open(tmp_path / "b" / DONE))["code"] == job.code
    (tmp_path / "b" / "units").mkdir()
    (tmp_path / "b" / "units" / "u.json").write_text("{}")
    (tmp_path / "b" / "scratch.txt").write_text("old")
    job = ToyJob(tmp_path)
    job.stages[1].keep = ("units",)
    job.run(force=["b"])
    assert (tmp_path / "b" / "units" / "u.json").read_text() == "{}" and not (tmp_path / "b" / "scratch.txt").exists()
    assert open(tmp_path / "b" / "out.txt").read() == "x" and "code" not in json.load(open(tmp_path / "b" / DONE))
    job = ToyJob(tmp_path)
    job.run(force=["b"])  # without keep: emptied
    assert not (tmp_path / "b" / "units").exists()


def test_interrupted_stage_resumes(tmp_path):
    job = ToyJob(tmp_path, fail="b")
    with pytest.raises(RuntimeError, match="cut"):
        job.run()
    assert os.path.exists(tmp_path / "b" / START) and not os.path.exists(tmp_path / "b" / DONE)
    job = ToyJob(tmp_path)
    assert acts(job.plan()) == [("a", "skip"), ("b", "resume"), ("c", "run")]
    job.run()
    assert job.calls == [("b", True), ("c", False)] and open(tmp_path / "b" / "out.txt").read() == "xx"


def test_restore_keeps_the_record_and_downstream(tmp_path):
    ToyJob(tmp_path).run()
    ids = {n: json.load(open(tmp_path / n / DONE))["id"] for n in "abc"}
    job = ToyJob(tmp_path, missing={"a"})
    assert acts(job.plan()) == [("a", "restore"), ("b", "skip"), ("c", "skip")]
    job.run()
    assert job.calls == [("a", True)]
    rec = json.load(open(tmp_path / "a" / DONE))
    assert rec["id"] == ids["a"] and "restored" in rec
    assert acts(ToyJob(tmp_path).plan()) == [("a", "skip"), ("b", "skip"), ("c", "skip")]


def test_bad_folders_and_names_raise_before_anything_runs(tmp_path):
    ToyJob(tmp_path).run()
    job = ToyJob(tmp_path, settings={"b": 2})
    with pytest.raises(ValueError, match=r"stage b: .* was made with other settings \(differing: \['x'\]\)"):
        job.plan()
    job.plan(["a"])  # an unselected stage that does not match is no error ...
    with pytest.raises(ValueError, match="made with other settings"):
        job.plan(["c"])  # ... unless a selected stage needs it
    job.run(force=["b"])  # --force replaces it
    assert [c[0] for c in job.calls] == ["b", "c"]
    with pytest.raises(ValueError, match=r"unknown --stages stage 'z'; valid stages are \['a', 'b', 'c'\] \(or 'all'\)"):
        ToyJob(tmp_path).plan(["z"])
    fresh = tmp_path / "fresh"
    with pytest.raises(ValueError, match=r"stage b needs a \(new\), which is not finished and not selected"):
        ToyJob(fresh).plan(["b"])
    os.makedirs(fresh / "a")
    (fresh / "a" / "stray.txt").write_text("?")
    with pytest.raises(ValueError, match="exists but was not made by toy"):
        ToyJob(fresh).plan()
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        ToyJob(tmp_path / "file").plan()
    (tmp_path / "c" / DONE).write_text("{not json")
    with pytest.raises(ValueError, match="use --force"):
        ToyJob(tmp_path).plan()
    assert ToyJob(fresh / "x").calls == []


def test_helpers():
    assert diff_keys({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"b": 1, "c": 5}, "e": 3}) == ["a.c", "d", "e"]
    assert fmt_s(5.04) == "5.0 s" and fmt_s(150) == "2.5 min"
