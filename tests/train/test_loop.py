"""The run loop: exact resume after a hard kill, the NaN guard, refusal to overwrite, the
metrics log, evaluation hook and iterable data."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.train.checkpoint import Checkpointer, CheckpointError
from eventvla_jax.train.loop import NonFiniteError, existing_steps, read_metrics, train
from eventvla_jax.train.optim import TrainConfig

from . import run_standin
from .standin import TRAINABLE, StandIn, loss_fn, make_batch
from .standin import snapshot as _snapshot

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STEPS, SAVE_EVERY = 12, 3




@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    res = run_standin.run(d, STEPS, SAVE_EVERY)
    return d, res


def test_uninterrupted_run_logs_and_saves(reference):
    d, res = reference
    assert res.start_step == 0 and res.end_step == STEPS
    recs = read_metrics(d)
    assert [r["step"] for r in recs] == list(range(STEPS))
    assert all(r["finite"] for r in recs)
    assert {"loss", "mse", "reg", "grad_norm", "lr"} <= set(recs[0])
    np.testing.assert_allclose([r["lr"] for r in recs], [1e-2] * 5 + [5e-3] * 7, rtol=1e-6)
    assert existing_steps(d / "checkpoints") == [9, 12]  # keep = 2
    assert [h["loss"] for h in res.history] == [r["loss"] for r in recs]
    assert recs[-1]["loss"] < recs[0]["loss"]
    # the passed-in model now holds the final parameters
    assert np.array_equal(np.asarray(res.model.l2.kernel[...]), np.asarray(res.state.params["l2"]["kernel"][...]))


def test_resume_after_kill_equals_uninterrupted_run(reference, tmp_path):
    _, ref = reference
    ref_losses = [h["loss"] for h in ref.history]
    run_dir = tmp_path / "killed"
    # 0-based: steps 0..5 ran; checkpoint 3 is on disk and checkpoint 6 was started just before
    # the kill, so it is usually left half-written (an orbax tmp directory) and resume starts at 3.
    die_after = 5
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-m", "tests.train.run_standin", str(run_dir), "--steps", str(STEPS),
                           "--save-every", str(SAVE_EVERY), "--die-after", str(die_after)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 137, proc.stderr[-3000:]
    steps_on_disk = existing_steps(run_dir / "checkpoints")
    assert steps_on_disk and max(steps_on_disk) <= die_after + 1 and max(steps_on_disk) < STEPS
    killed = read_metrics(run_dir)
    assert [r["step"] for r in killed] == list(range(die_after + 1))
    # a different process computes the same numbers
    assert [r["loss"] for r in killed] == ref_losses[:die_after + 1]

    res = run_standin.run(run_dir, STEPS, SAVE_EVERY, resume=True)
    assert res.start_step == max(steps_on_disk) and res.end_step == STEPS
    assert [h["loss"] for h in res.history] == ref_losses[res.start_step:]
    recs = read_metrics(run_dir)
    assert [r["step"] for r in recs] == list(range(STEPS))  # each step once
    assert [r["loss"] for r in recs] == ref_losses
    for a, b in zip(jax.tree.leaves(ref.state.params), jax.tree.leaves(res.state.params)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def _cfg(**kw):
    base = dict(lr=1e-2, batch_size=8, num_steps=10, save_every=2, keep=2, log_every=1000, seed=1)
    base.update(kw)
    return TrainConfig(**base)


def test_nan_loss_stops_with_named_term_and_keeps_last_good_checkpoint(tmp_path):
    def batches(step, key):
        b = make_batch(key, 8)
        if step == 5:
            b = {"x": b["x"].at[2, 1].set(jnp.nan), "y": b["y"]}
        return b

    model = StandIn(nnx.Rngs(0))
    with pytest.raises(NonFiniteError, match=r"step 5: mse .*last good checkpoint: step 4") as e:
        train(model, loss_fn, batches, _cfg(), TRAINABLE, tmp_path, progress=False)
    assert e.value.step == 5 and e.value.terms == ["mse"]
    assert existing_steps(tmp_path / "checkpoints") == [2, 4]
    recs = read_metrics(tmp_path)
    assert recs[-1]["step"] == 5 and recs[-1]["mse"] == "nan" and recs[-1]["finite"] is False
    # the model holds the last good state (after steps 0..4), finite
    leaves = jax.tree.leaves(nnx.state(model, nnx.Param))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert int(model.calls[...]) == 5


def test_nan_gradient_is_named_grad_norm(tmp_path):
    def sqrt_loss(model, batch, step):
        loss, m = loss_fn(model, batch, step)
        # sqrt(|0 * B|^2) is 0 but its gradient is 0/0 = nan when flag == 0
        extra = jnp.sqrt(jnp.sum(jnp.square(model.lora_b[...] * batch["flag"][0])))
        return loss + extra, m

    def batches(step, key):
        b = make_batch(key, 8)
        return dict(b, flag=jnp.full((8,), 0.0 if step == 1 else 1.0))

    with pytest.raises(NonFiniteError, match="step 1: grad norm .*no checkpoint was saved yet") as e:
        train(StandIn(nnx.Rngs(0)), sqrt_loss, batches, _cfg(save_every=5), TRAINABLE, tmp_path, progress=False)
    assert e.value.terms == ["grad norm"]
    assert np.isfinite(e.value.metrics["loss"]) and not np.isfinite(e.value.metrics["grad_norm"])
    assert existing_steps(tmp_path / "checkpoints") == []


def test_refuses_to_overwrite_and_bad_resume(reference, tmp_path):
    d, _ = reference
    before = _snapshot(d)
    cfg = run_standin.config(STEPS, SAVE_EVERY)
    args = (loss_fn, run_standin.batches)
    with pytest.raises(CheckpointError, match="already holds checkpoints"):
        train(StandIn(nnx.Rngs(0)), *args, cfg, TRAINABLE, d, meta={"model": "standin"}, progress=False)
    with pytest.raises(CheckpointError, match="training config mismatch .*lr"):
        train(StandIn(nnx.Rngs(0)), *args, cfg.replace(lr=0.5), TRAINABLE, d, resume=True,
              meta={"model": "standin"}, progress=False)
    with pytest.raises(CheckpointError, match="meta/config mismatch"):
        train(StandIn(nnx.Rngs(0)), *args, cfg, TRAINABLE, d, resume=True, meta={"model": "other"}, progress=False)
    assert _snapshot(d) == before
    with pytest.raises(CheckpointError, match="no checkpoint found"):
        train(StandIn(nnx.Rngs(0)), *args, cfg, TRAINABLE, tmp_path / "new", resume=True, progress=False)
    with pytest.raises(ValueError, match="TrainConfig"):
        train(StandIn(nnx.Rngs(0)), *args, {"lr": 1.0}, TRAINABLE, tmp_path / "x")


def test_eval_hook_and_iterable_batches(tmp_path, capsys):
    data = [make_batch(jax.random.key(i), 8) for i in range(4)]
    seen = []

    def eval_fn(model, step):
        seen.append(step)
        return {"val_mse": jnp.mean((model(data[0]["x"]) - data[0]["y"]) ** 2)}

    res = train(StandIn(nnx.Rngs(0)), loss_fn, iter(data), _cfg(num_steps=4, eval_every=2), TRAINABLE, tmp_path,
                eval_fn=eval_fn, progress=True)
    assert seen == [2, 4] and len(res.evals) == 2
    # the compiling first step is announced and timed; rate and ETA come from the steps after it
    err = capsys.readouterr().err.splitlines()
    assert re.fullmatch(r"\[train\] compiling the train step with the first batch \.\.\. \d+\.\d s "
                        r"\(compile and first step\)", err[0]), err
    assert re.search(r"step 4/4 \(100\.0%\) loss \S+ \| \d+\.\d\d it/s \| ETA 0s", "\n".join(err)), err
    evals = read_metrics(tmp_path, "eval")
    assert [r["step"] for r in evals] == [1, 3] and all(np.isfinite(r["val_mse"]) for r in evals)
    with open(tmp_path / "train_config.json") as f:
        assert json.load(f)["train_config"]["num_steps"] == 4
    ck = Checkpointer(tmp_path / "checkpoints", read_only=True)
    assert ck.all_steps() == [2, 4]
    ck.close()


def test_fresh_run_keeps_an_old_log_and_resume_drops_only_a_torn_last_line(reference, tmp_path, capsys):
    # a fresh run into a folder with a log but no checkpoint: the old log is rotated, not deleted
    old = "".join(json.dumps({"kind": "train", "step": s, "loss": 1.0}) + "\n" for s in range(30))
    (tmp_path / "metrics.jsonl").write_text(old)
    (tmp_path / "metrics.jsonl.1").write_text("older\n")
    train(StandIn(nnx.Rngs(0)), loss_fn, run_standin.batches, _cfg(num_steps=2), TRAINABLE, tmp_path, progress=False)
    assert (tmp_path / "metrics.jsonl.2").read_text() == old and (tmp_path / "metrics.jsonl.1").read_text() == "older\n"
    assert "metrics.jsonl.2" in capsys.readouterr().err
    assert [r["step"] for r in read_metrics(tmp_path)] == [0, 1]
    # resume: a last line cut by a kill is dropped, any other unparsable line is an error naming it
    import shutil

    d, _ = reference
    run = tmp_path / "resumed"
    shutil.copytree(d, run)
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    cfg = run_standin.config(STEPS, SAVE_EVERY)
    args = (StandIn(nnx.Rngs(0)), loss_fn, run_standin.batches, cfg, TRAINABLE, run)
    (run / "metrics.jsonl").write_text("".join(lines[:2] + ["{not json\n"] + lines[2:]))
    with pytest.raises(ValueError, match=r"metrics.jsonl line 3 is not a JSON record"):
        train(*args, resume=True, meta={"model": "standin"}, progress=False)
    (run / "metrics.jsonl").write_text("".join(lines) + '{"kind": "train", "st')  # torn by a kill
    train(*args, resume=True, meta={"model": "standin"}, progress=False)
    assert (run / "metrics.jsonl").read_text() == "".join(lines)


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"),
                                   ValueError("RESOURCE_EXHAUSTED: Error writing local file: [OS error: No space "
                                              "left on device]")])
def test_disk_full_while_checkpointing_names_the_last_good_step(tmp_path, monkeypatch, error):
    import orbax.checkpoint as ocp

    from eventvla_jax.train.checkpoint import DiskFullError

    real = ocp.CheckpointManager.save

    def save(self, step, *a, **kw):
        if step == 6:
            raise error
        return real(self, step, *a, **kw)

    monkeypatch.setattr(ocp.CheckpointManager, "save", save)
    with pytest.raises(DiskFullError, match=r"disk is full .*saving step 6.*last good checkpoint is step 4 .*"
                                            r"resume=True") as e:
        train(StandIn(nnx.Rngs(0)), loss_fn, run_standin.batches, _cfg(), TRAINABLE, tmp_path, progress=False)
    assert e.value.errno == 28 and e.value.last_good == 4
    assert existing_steps(tmp_path / "checkpoints") == [2, 4]


def test_prefetched_batches_train_exactly_as_batches_made_in_the_loop(reference, tmp_path):
    _, ref = reference  # the reference run uses the default prefetch (3 worker threads)
    res = train(StandIn(nnx.Rngs(0)), loss_fn, run_standin.batches, run_standin.config(STEPS, SAVE_EVERY),
                TRAINABLE, tmp_path, meta={"model": "standin"}, progress=False, prefetch=0)
    assert [h["loss"] for h in res.history] == [h["loss"] for h in ref.history]
    for a, b in zip(jax.tree.leaves(res.state.params), jax.tree.leaves(ref.state.params)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_prefetch_raises_the_batch_error_of_its_step_and_refuses_bad_values(tmp_path):
    def batches(step, key):
        if step == 3:
            raise OSError("shard 7 unreadable")
        return make_batch(key, 8)

    with pytest.raises(OSError, match="shard 7 unreadable"):
        train(StandIn(nnx.Rngs(0)), loss_fn, batches, _cfg(), TRAINABLE, tmp_path / "a", progress=False, prefetch=2)
    recs = read_metrics(tmp_path / "a")
    assert [r["step"] for r in recs] == [0, 1, 2]  # steps before the bad batch ran and were logged
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="prefetch must be an int >= 0"):
            train(StandIn(nnx.Rngs(0)), loss_fn, batches, _cfg(), TRAINABLE, tmp_path / "b", prefetch=bad)


def test_prefetcher_hands_items_out_in_step_order():
    from eventvla_jax.train.loop import _Prefetcher

    import threading
    import time as _time

    def make(s):
        _time.sleep(0.02 * (s % 3 == 0))  # some items finish after later ones
        return (s, threading.current_thread().name)

    f = _Prefetcher(make, 2, 9, workers=3)
    got = [f.get(s) for s in range(2, 9)]
    assert [g[0] for g in got] == list(range(2, 9))
    assert all(name.startswith("batch") for _, name in got)
    f.close()
    f = _Prefetcher(make, 0, 5, workers=2)
    with pytest.raises(RuntimeError, match="step 1 requested out of order"):
        f.get(1)
    f.close()
    inline = _Prefetcher(make, 0, 3, workers=0)
    assert inline.get(2)[1] == threading.current_thread().name
