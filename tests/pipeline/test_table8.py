"""eventvla_jax.pipeline.table8: the Table 8 job on the stage engine (planning and checks only; nothing trains)."""
import dataclasses
import io

import pytest

import configs
from eventvla_jax.pipeline.table8 import STAGES, Table8, Table8Config


def test_tiny_preset_plans_every_stage_and_checks_names(tmp_path):
    cfg = configs.get("tiny", "table8")
    assert isinstance(cfg, Table8Config) and configs.names("table8") == ("small", "tiny")
    job = Table8(cfg, str(tmp_path / "run"), str(tmp_path / "results"), progress=None, out=io.StringIO())
    assert job.stage_names() == STAGES
    plan = job.plan()
    assert [(s.name, a) for s, a in plan] == [(n, "run") for n in STAGES]
    assert all(s.dir == str(tmp_path / "run" / s.name) for s, _ in plan)
    assert job.by_name["train_ts"].settings["policy"]["event_repr"] == "time_surface"
    with pytest.raises(ValueError, match=r"unknown --stages stage 'sim'; valid stages are \['simulator'"):
        job.plan(["sim"])
    with pytest.raises(ValueError, match=r"stage eval needs simulator \(new\), train_prei \(new\), train_ts \(new\)"):
        job.plan(["eval"])
    assert not (tmp_path / "run").exists()  # planning writes nothing


def test_bad_configs_fail_before_anything_runs(tmp_path):
    cfg = configs.get("tiny", "table8")
    with pytest.raises(ValueError, match="unknown low-light level"):
        dataclasses.replace(cfg, levels=("clean", "dusk"))
    with pytest.raises(ValueError, match="tasks given for suites"):
        Table8(dataclasses.replace(cfg, tasks={"goal": ("open_middle_drawer",)}), str(tmp_path), str(tmp_path),
               progress=None)
    with pytest.raises(ValueError, match="unknown rgb2event config 'huge'"):
        Table8(dataclasses.replace(cfg, simulator="huge"), str(tmp_path), str(tmp_path), progress=None)


def test_set_overrides_rename_the_run_and_bad_fields_exit(tmp_path, capsys):
    from eventvla_jax.pipeline import table8

    with pytest.raises(SystemExit):
        table8.main(["--set", "nope=1", "--out", str(tmp_path / "o")])
    assert "unknown field 'nope'; valid Table8Config fields are" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        table8.main(["--set", "trials=0", "--out", str(tmp_path / "o")])
    assert "Table8Config.trials must be an int >= 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown --stages stage"):  # a valid --set reaches the job (then the plan fails)
        table8.main(["--set", "trials=3", "--stages", "nope", "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()
