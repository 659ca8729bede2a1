"""experiments/device/run.sh on the CPU (SETUP=/dev/null: no wheels to install): a campaign's @check lines keep
their record only when the check was not cut short, so a check that ran out of time runs again next call."""
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHECK = """import json, sys
rc = int(sys.argv[1])
path = sys.argv[sys.argv.index("--json") + 1]
json.dump({"rc": rc}, open(path, "w"))
print("check ran with exit", rc)
sys.exit(rc)
"""


def _call(work: Path, out: Path) -> str:
    out.mkdir(exist_ok=True)
    env = dict(os.environ, SETUP="/dev/null", OUT=str(out), LIMIT="120", PYTHONPATH=str(ROOT),
               PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    res = subprocess.run(["bash", "experiments/device/run.sh", "t"], cwd=work, env=env, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def test_a_check_cut_short_keeps_no_record_and_runs_again(tmp_path):
    work = tmp_path / "w"
    (work / "experiments" / "device" / "campaigns").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "device" / "run.sh", work / "experiments" / "device" / "run.sh")
    (work / "chk.py").write_text(CHECK)
    lines = {"cut": "chk.py 124", "ok": "chk.py 0", "below": "chk.py 1"}  # 124: what `timeout` exits with
    (work / "experiments" / "device" / "campaigns" / "t.txt").write_text(
        "# checks only\n" + "".join(f"@check {a}\n" for a in lines.values()))
    rec = {k: work / "runs" / "t" / "checks" / f"{hashlib.md5(a.encode()).hexdigest()[:10]}.json"
           for k, a in lines.items()}
    log = _call(work, tmp_path / "o1")
    assert not rec["cut"].exists() and rec["cut"].with_suffix(".json.part").exists()
    assert "cut short or without a record (exit 124)" in log
    assert json.loads(rec["ok"].read_text()) == {"rc": 0}
    assert json.loads(rec["below"].read_text()) == {"rc": 1}  # a finished check's own verdict is a record
    man = json.loads((tmp_path / "o1" / "t.manifest.json").read_text())
    assert {f"checks/{p.name}" for p in rec.values() if p.exists()} <= set(man["files"])
    log = _call(work, tmp_path / "o2")  # the next call runs only the cut check again
    assert log.count("[run.sh] check (") == 1 and "chk.py 124" in log


def test_a_fresh_machine_starts_from_the_campaigns_seed_unless_it_carries_progress(tmp_path):
    """run.sh imports experiments/device/seeds/NAME.* where the machine has no runs/NAME and no .carry/NAME.*;
    the progress of the campaign's own calls (.carry/) takes precedence; an existing runs/NAME is kept."""
    from eventvla_jax.pipeline.transfer import export_run

    work = tmp_path / "w"
    (work / "experiments" / "device" / "campaigns").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "device" / "run.sh", work / "experiments" / "device" / "run.sh")
    (work / "chk.py").write_text(CHECK)
    (work / "experiments" / "device" / "campaigns" / "t.txt").write_text("@check chk.py 0\n")
    for what, dest in (("seed", work / "experiments" / "device" / "seeds"), ("carry", tmp_path / "carry_files")):
        src = tmp_path / what / "t"
        (src / "v").mkdir(parents=True)
        (src / "v" / f"{what}.json").write_text(json.dumps({"from": what}))
        export_run(src, dest, "t")
    carry = tmp_path / "carry_files"
    _call(work, tmp_path / "o1")  # fresh: the seed
    assert (work / "runs" / "t" / "v" / "seed.json").exists()
    assert not (work / "runs" / "t" / "v" / "carry.json").exists()
    _call(work, tmp_path / "o2")  # runs/t exists: nothing imported over it
    assert sorted(p.name for p in (work / "runs" / "t" / "v").iterdir()) == ["seed.json"]
    shutil.rmtree(work / "runs")
    shutil.copytree(carry, work / ".carry")
    _call(work, tmp_path / "o3")  # carried progress wins over the seed
    assert (work / "runs" / "t" / "v" / "carry.json").exists()
    assert not (work / "runs" / "t" / "v" / "seed.json").exists()


FAKE_RUN_ALL = """import sys
print("run_all got:", " ".join(sys.argv[1:]))
"""


def test_a_line_with_from_evaluates_its_release_alone(tmp_path):
    """A `--from RELEASE` line gets neither the first line's demos nor --reuse, and does not become the line the
    later ones reuse; ordinary lines still reuse the first ordinary one."""
    work = tmp_path / "w"
    (work / "experiments" / "device" / "campaigns").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "device" / "run.sh", work / "experiments" / "device" / "run.sh")
    (work / "experiments" / "run_all.py").write_text(FAKE_RUN_ALL)
    (work / "experiments" / "device" / "campaigns" / "t.txt").write_text(
        "rel  --from results/policies/x.manifest.json --set run.event_frames=interp\n"
        "a    --config tiny\n"
        "rel2 --set run.trials=2 --from results/policies/y.manifest.json\n"
        "b    --config tiny --set run.trials=3\n")
    log = _call(work, tmp_path / "o1")
    got = {ln.split("--out runs/t/")[1].split()[0]: ln for ln in log.splitlines() if ln.startswith("run_all got:")}
    assert set(got) == {"rel", "a", "rel2", "b"}, log
    assert "--reuse" not in got["rel"] and "--reuse" not in got["a"] and "--reuse" not in got["rel2"]
    assert got["b"].rstrip().endswith("--reuse runs/t/a")


def test_an_at_seed_line_starts_from_another_campaigns_seed_and_the_first_line_reuses_it(tmp_path):
    """`@seed OTHER`: a fresh machine imports experiments/device/seeds/OTHER.* into runs/NAME, the first ordinary
    line gets --reuse of the seed's run folder, later lines reuse the first; a missing seed stops the call."""
    from eventvla_jax.pipeline.transfer import export_run

    work = tmp_path / "w"
    (work / "experiments" / "device" / "campaigns").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "device" / "run.sh", work / "experiments" / "device" / "run.sh")
    (work / "experiments" / "run_all.py").write_text(FAKE_RUN_ALL)
    src = tmp_path / "seedsrc" / "other"
    (src / "s0").mkdir(parents=True)
    (src / "s0" / "rec.json").write_text("{}")
    export_run(src, work / "experiments" / "device" / "seeds", "other")
    plan = work / "experiments" / "device" / "campaigns" / "t.txt"
    plan.write_text("# stage 3 variants on other's stages 1-2\n@seed other\n"
                    "a    --config tiny\nrel  --from results/policies/x.manifest.json\nb    --config tiny --set run.trials=3\n")
    log = _call(work, tmp_path / "o1")
    assert (work / "runs" / "t" / "s0" / "rec.json").exists()
    got = {ln.split("--out runs/t/")[1].split()[0]: ln for ln in log.splitlines() if ln.startswith("run_all got:")}
    assert set(got) == {"a", "rel", "b"}, log
    assert got["a"].rstrip().endswith("--reuse runs/t/s0") and "--reuse" not in got["rel"]
    assert got["b"].rstrip().endswith("--reuse runs/t/a")
    plan.write_text("@seed nowhere\na --config tiny\n")
    shutil.rmtree(work / "runs")
    env = dict(os.environ, SETUP="/dev/null", OUT=str(tmp_path / "o2"), LIMIT="120", PYTHONPATH=str(ROOT))
    (tmp_path / "o2").mkdir()
    res = subprocess.run(["bash", "experiments/device/run.sh", "t"], cwd=work, env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "@seed nowhere: no experiments/device/seeds/nowhere.manifest.json" in res.stdout
    assert not (work / "runs").exists()


def test_a_failed_gate_stops_the_campaign_in_this_call_and_the_next(tmp_path):
    """`@gate`: a passed gate lets the lines after it run; one that finished with a nonzero exit stops them now and in
    every later call (its exit travels beside the record); a gate cut short stops this call and runs again next."""
    work = tmp_path / "w"
    (work / "experiments" / "device" / "campaigns").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "device" / "run.sh", work / "experiments" / "device" / "run.sh")
    (work / "chk.py").write_text(CHECK)
    plan = work / "experiments" / "device" / "campaigns" / "t.txt"
    plan.write_text("@gate chk.py 0\n@check chk.py 5\n@gate chk.py 1\n@check chk.py 7\n")
    rec = lambda a: work / "runs" / "t" / "checks" / f"{hashlib.md5(a.encode()).hexdigest()[:10]}.json"  # noqa: E731
    log = _call(work, tmp_path / "o1")
    assert rec("chk.py 0").exists() and rec("chk.py 5").exists()  # the passed gate let the next line run
    assert json.loads(rec("chk.py 1").read_text()) == {"rc": 1} and (rec("chk.py 1").parent / (rec("chk.py 1").name + ".exit")).read_text().strip() == "1"
    assert "gate failed (exit 1" in log and not rec("chk.py 7").exists()
    man = json.loads((tmp_path / "o1" / "t.manifest.json").read_text())
    assert f"checks/{rec('chk.py 1').name}.exit" in man["files"]  # the verdict travels with the export
    log = _call(work, tmp_path / "o2")  # the next call: the failed gate still stops it, nothing runs again
    assert "gate failed (exit 1" in log and "[run.sh] check (" not in log and not rec("chk.py 7").exists()
    plan.write_text("@gate chk.py 124\n@check chk.py 9\n")  # cut short (what `timeout` exits with)
    log = _call(work, tmp_path / "o3")
    assert "gate not passed yet" in log and not rec("chk.py 9").exists() and not rec("chk.py 124").exists()
