"""Training (a few steps reduce the loss), the train / eval scripts end to end on the tiny config,
checkpoint restore and its failure paths."""
from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.rgb2event import RGB2EventConfig, load_simulator, new_simulator, train_rgb2event
from eventvla_jax.train.checkpoint import CheckpointError
from tests._scripts import load_script


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, tiny_cfg):
    script = load_script("train_rgb2event")
    run = tmp_path_factory.mktemp("r2e") / "run"
    res = script.main(["--config", "tiny", "--run-dir", str(run), "--steps", "8", "--quiet"])
    return run, res


def test_train_script_and_restore(trained_run, tiny_cfg, capsys):
    run, res = trained_run
    assert res.end_step == 8 and (run / "metrics.jsonl").exists()
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs if r["kind"] == "train"] == list(range(8))
    # a few steps reduce the loss (L_sim(prei) + L_sim(ts)); the run is deterministic in the seed
    losses = [r["loss"] for r in recs if r["kind"] == "train"]
    assert all(np.isfinite(losses)) and np.mean(losses[-3:]) < 0.85 * losses[0], losses
    assert recs[0]["loss"] == pytest.approx(recs[0]["loss_prei"] + recs[0]["loss_ts"], rel=1e-5)
    model, cfg, side = load_simulator(run, tiny_cfg)
    assert cfg == tiny_cfg and side["step"] == 8
    meta = side["meta"]
    assert meta["split"] == {"train": [0, 1, 2], "heldout": [3, 4]}
    got = jax.tree.leaves(nnx.state(model, nnx.Param))
    want = jax.tree.leaves(nnx.state(res.model, nnx.Param))
    assert len(got) == len(want) and all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(got, want))
    fresh = jax.tree.leaves(nnx.state(new_simulator(tiny_cfg), nnx.Param))
    assert not all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(got, fresh))
    # a config that differs from the saved one is refused
    other = RGB2EventConfig(name="tiny", data=tiny_cfg.data, model=tiny_cfg.model, train=tiny_cfg.train,
                            lambda_grad=0.5)
    with pytest.raises(CheckpointError, match="lambda_grad"):
        load_simulator(run, other)
    with pytest.raises(CheckpointError):
        load_simulator(run.parent / "missing")


def test_eval_script_prints_table(trained_run, tmp_path, capsys):
    script = load_script("eval_rgb2event")
    run, _ = trained_run
    png, js = tmp_path / "viz.png", tmp_path / "m.json"
    res = script.main(["--config", "tiny", "--run-dir", str(run), "--png", str(png), "--json", str(js),
                       "--examples", "2"])
    out = capsys.readouterr().out
    assert "| Time surface |" in out and "| PREI |" in out and "MS-SSIM uses 2 of 5 scales" in out
    for rep in ("prei", "ts"):
        r = res[rep]
        assert 0 <= r["MAE"] <= r["RMSE"] <= 1 and 0 < r["PSNR"] < 100 and -1 <= r["MS-SSIM"] <= 1
        assert r["Edge-L1"] >= 0
    assert res["n"]["samples"] == 2 * (10 - 1)  # 2 held-out trajectories x steps first_step=1..9
    from PIL import Image

    im = Image.open(png)
    assert im.size[0] > 5 * 32 and im.size[1] > 2 * 32
    assert json.loads(js.read_text())["heldout"] == [3, 4]


def test_train_refuses_heldout_data(tiny_cfg, tmp_path):
    from eventvla_jax.rgb2event import build_dataset

    held = build_dataset(tiny_cfg.data, [3])
    with pytest.raises(ValueError, match="training trajectories"):
        train_rgb2event(tiny_cfg, tmp_path / "bad", data=held, steps=1, progress=False)
    with pytest.raises(ValueError, match="history"):
        RGB2EventConfig(name="x", data=tiny_cfg.data, model=tiny_cfg.model.__class__(history=2),
                        train=tiny_cfg.train)


@pytest.mark.slow  # a whole script run (~10 s on 2 CPU cores)
def test_bench_script_runs_tiny(capsys):
    script = load_script("bench_rgb2event")
    rows = script.main(["--config", "tiny", "--batch", "1", "--repeats", "1", "--frames", "5"])
    out = capsys.readouterr().out
    assert [r["path"] for r in rows] == ["dvs_prei @ 5 frames/step", "learned_prei", "learned_ts"]
    assert all(r["maps_per_s"] > 0 for r in rows) and "| learned_prei |" in out and "32x32" in out
