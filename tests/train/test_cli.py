"""eventvla_jax.train.cli: the stage scripts' --set on the experiment, checked before anything trains."""
import pytest

import configs
from eventvla_jax.train import cli
from tests._scripts import load_script


def test_set_reaches_the_experiment():
    a = cli.parser("x").parse_args(["--config", "tiny", "--set", "train.lr=3e-4", "--set", "policy.use_wrist=true",
                                    "--set", "stages.batch_size=4"])
    exp = cli.experiment(a)
    base = configs.get("tiny")
    assert exp.train.lr == 3e-4 and exp.policy.use_wrist and not base.policy.use_wrist
    assert exp.pretrain.batch_size == exp.distill.batch_size == exp.train.batch_size == 4
    assert cli.experiment(cli.parser("x").parse_args([])) == base


@pytest.mark.parametrize("name", ["pretrain_rgb", "distill_events", "train_eventvla"])
def test_bad_set_exits_before_training(tmp_path, name):
    script = load_script(name)
    with pytest.raises(SystemExit, match=r"unknown section 'run'; valid sections are \['policy'"):
        script.main(["--run-dir", str(tmp_path / "r"), "--set", "run.trials=3"])
    with pytest.raises(SystemExit, match="unknown TrainConfig fields"):
        script.main(["--run-dir", str(tmp_path / "r"), "--set", "train.nope=1"])
    with pytest.raises(SystemExit, match="unknown experiment config 'huge'"):
        script.main(["--run-dir", str(tmp_path / "r"), "--config", "huge"])
    assert not (tmp_path / "r").exists()
