"""experiments/eval_cross.py: bad inputs fail before anything runs; (slow) an end-to-end run on the tiny env."""
import importlib.util
import json
import os

import pytest
from flax import nnx

from eventvla_jax.train.checkpoint import Checkpointer, CheckpointError

from .conftest import LEVELS, PCFG, WAIT

_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "experiments", "eval_cross.py")


def _script():
    spec = importlib.util.spec_from_file_location("eval_cross", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, policy, tokenizer):
    d = tmp_path_factory.mktemp("run") / "checkpoints"
    ck = Checkpointer(d)
    ck.save({"params": nnx.state(policy, nnx.Param)}, step=7,
            meta={"policy_config": PCFG.to_dict(), "tokenizer": tokenizer.to_json()}, force=True)
    ck.close()
    return str(d.parent)


class Factory:
    def __init__(self, env):
        self.env, self.calls = env, []

    def __call__(self, suite, ecfg):
        self.calls.append((suite, ecfg))
        if suite != "tiny":
            raise ValueError(f"unknown suite {suite!r}; valid: ['tiny']")
        assert ecfg.image_size == self.env.cfg.image_size and ecfg.history == self.env.cfg.history
        return self.env


def _args(tmp_path, ckpt, *extra):
    return ["--run", "r", "--out", str(tmp_path), "--suites", "tiny", "--levels", *LEVELS, "--trials", "1",
            "--batch", "2", "--wait-steps", str(WAIT), "--quiet", "--method", f"Ours={ckpt}", *extra]


def test_bad_inputs_fail_before_running(tmp_path, ckpt, env_ev):
    m = _script()
    f = Factory(env_ev)
    with pytest.raises(ValueError, match="unknown low-light level 'll_night'"):
        m.main(_args(tmp_path, ckpt) + ["--levels", "clean", "ll_night"], env_factory=f)
    with pytest.raises(ValueError, match="unknown suite 'kitchen'"):
        m.main(["--run", "r", "--suites", "spatial", "kitchen", "--method", f"A={ckpt}"])  # the real registry
    with pytest.raises(CheckpointError, match="missing"):
        m.main(_args(tmp_path, ckpt, "--method", f"B={tmp_path / 'nope'}"), env_factory=f)
    with pytest.raises(ValueError, match="NAME=DIR"):
        m.main(_args(tmp_path, ckpt, "--method", "just-a-dir"), env_factory=f)
    with pytest.raises(ValueError, match="unique"):
        m.main(_args(tmp_path, ckpt, "--method", f"Ours={ckpt}:no_events"), env_factory=f)
    assert f.calls == []  # nothing built so far
    with pytest.raises(ValueError, match="unknown suite 'spatial'"):
        m.main(_args(tmp_path, ckpt) + ["--suites", "spatial"], env_factory=f)
    with pytest.raises(ValueError, match=r"unknown task names \['lift'\]"):
        m.main(_args(tmp_path, ckpt, "--tasks", "timed", "lift"), env_factory=f)
    with pytest.raises(ValueError, match="replan 9 must be <="):
        m.main(_args(tmp_path, ckpt, "--replan", "9"), env_factory=f)
    with pytest.raises(ValueError, match="--trials must be >= 1"):
        m.main(_args(tmp_path, ckpt) + ["--trials", "0"], env_factory=f)
    assert not os.path.exists(tmp_path / "r")  # nothing was written


@pytest.mark.slow
def test_end_to_end_on_the_tiny_env(tmp_path, ckpt, env_ev, env_plain):
    m = _script()

    def factory(suite, ecfg):
        return env_ev if ecfg.events else env_plain

    paths = m.main(_args(tmp_path, ckpt, "--method", f"Ours w/o event={ckpt}:no_events", "--videos"),
                   env_factory=factory)
    doc = json.load(open(paths["json"]))
    assert doc["methods"] == ["Ours", "Ours w/o event"] and doc["levels"] == LEVELS and doc["suites"] == ["tiny"]
    for r in doc["rows"]:
        assert r["cells"]["tiny"]["n"] == 2 and r["cells"]["tiny"]["successes"] == 1  # "timed" succeeds
    assert doc["meta"]["methods"]["Ours"]["step"] == 7 and doc["meta"]["methods"]["Ours w/o event"]["use_events"] is False
    assert len(paths["videos"]) == 4 and all(os.path.exists(p) for p in paths["videos"])
    again = m.main(_args(tmp_path / "b", ckpt, "--method", f"Ours w/o event={ckpt}:no_events"), env_factory=factory)
    assert json.load(open(again["json"]))["rows"] == doc["rows"]  # reproducible (videos off: same episodes)
