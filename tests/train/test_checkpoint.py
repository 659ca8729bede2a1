"""Orbax checkpoints of a TrainState: exact round trip, keep-N / interval, and the failure
paths (missing, corrupt data, corrupt metadata, checksum, config and structure mismatch),
none of which may write to the directory."""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.train.checkpoint import Checkpointer, CheckpointError, flatten_state, load_params
from eventvla_jax.train.optim import TrainConfig, make_optimizer
from eventvla_jax.train.step import init_train_state, make_mesh, make_train_step, shard_batch

from .standin import TRAINABLE, StandIn, loss_fn, make_batch
from .standin import snapshot as _snapshot

CFG = TrainConfig(lr=1e-2, batch_size=8, num_steps=10, save_every=2, keep=2)
TX = make_optimizer(CFG)
MESH = make_mesh()
META = {"policy_config": {"width": 8}, "tokenizer": {"vocab": ["<pad>", "<unk>", "pick"]}}


def _host(x):
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.array(x)


def _fresh(seed=0):
    return init_train_state(StandIn(nnx.Rngs(seed)), TX, TRAINABLE, jax.random.key(seed + 11), MESH)


@pytest.fixture(scope="module")
def trained():
    graphdef, state = _fresh()
    step = make_train_step(graphdef, loss_fn, TX, TRAINABLE, MESH)
    for s in range(3):
        state, _ = step(state, shard_batch(make_batch(jax.random.key(s)), MESH))
    return state


@pytest.fixture(scope="module")
def saved(tmp_path_factory, trained):
    d = tmp_path_factory.mktemp("ck") / "checkpoints"
    ck = Checkpointer(d, keep=2, save_every=2)
    started = [ck.save(trained, step=s, train_config=CFG, meta=META) for s in (1, 2, 3, 4, 6)]
    ck.close()
    return d, started




def _copy_tree(src, dst):
    import shutil
    shutil.copytree(src, dst)
    return dst


def test_round_trip_is_exact_and_keeps_n(saved, trained):
    d, started = saved
    assert started == [False, True, False, True, True]  # every 2 steps
    ck = Checkpointer(d, read_only=True)
    assert ck.all_steps() == [4, 6]  # keep = 2
    _, template = _fresh(seed=5)  # different values, same structure
    state, side = ck.restore(template, train_config=CFG.replace(num_steps=99, save_every=7), meta=META)
    ck.close()
    assert side["step"] == 6 and side["meta"] == META and side["train_config"] == CFG.to_dict()
    for a, b in zip(jax.tree.leaves(trained), jax.tree.leaves(state)):
        assert a.dtype == b.dtype
        assert np.array_equal(_host(a), _host(b))
    assert jax.dtypes.issubdtype(state.rng.dtype, jax.dtypes.prng_key)
    assert state.params["l2"]["kernel"][...].sharding.is_fully_replicated
    assert int(state.step) == 3


def test_manifest_paths_and_checksums(trained):
    flat, manifest = flatten_state(trained)
    paths = [m["path"] for m in manifest]
    assert "params/l2/kernel" in paths and "rest/l1/kernel" in paths and "rng" in paths
    assert manifest[paths.index("rng")]["key_impl"]
    assert len(flat) == len(manifest)
    # a single changed word changes that leaf's checksum
    bumped = jax.tree.map(lambda x: x, trained)
    k = bumped.params["l2"]["kernel"]
    k[...] = k[...].at[0, 0].set(jnp.nextafter(k[...][0, 0], jnp.inf))
    _, manifest2 = flatten_state(bumped)
    diff = [a["path"] for a, b in zip(manifest, manifest2) if a["checksum"] != b["checksum"]]
    assert diff == ["params/l2/kernel"]


def test_missing_checkpoints(tmp_path):
    with pytest.raises(CheckpointError, match="missing"):
        Checkpointer(tmp_path / "nope", read_only=True)
    os.makedirs(tmp_path / "empty")
    ck = Checkpointer(tmp_path / "empty", read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match="no checkpoint found in .*empty"):
        ck.restore(template)
    ck.close()
    assert os.listdir(tmp_path / "empty") == []


def test_missing_step(saved):
    d, _ = saved
    ck = Checkpointer(d, read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match=r"step 2 is missing .*available steps: \[4, 6\]"):
        ck.restore(template, step=2)
    ck.close()


def _largest_data_file(step_dir):
    cands = []
    for root, _, files in os.walk(os.path.join(step_dir, "state")):
        if "ocdbt.process_" in root:
            continue  # per-process shards already merged into the top-level database
        if os.path.basename(root) == "d":
            cands += [os.path.join(root, f) for f in files]
    return max(cands, key=os.path.getsize)


def _flip(path, offset=None):
    data = bytearray(open(path, "rb").read())
    i = len(data) // 2 if offset is None else offset
    data[i] ^= 0xFF
    open(path, "wb").write(bytes(data))


def test_corrupt_array_file_raises_and_writes_nothing(saved, tmp_path):
    d = _copy_tree(saved[0], tmp_path / "ck")
    _flip(_largest_data_file(d / "6"))
    before = _snapshot(d)
    ck = Checkpointer(d, read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match=r"step 6: state arrays are unreadable") as e:
        ck.restore(template)
    assert str(d) in str(e.value)
    ck.close()
    assert _snapshot(d) == before
    # the older step is still fine
    ck = Checkpointer(d, read_only=True)
    state, _ = ck.restore(template, step=4)
    ck.close()
    assert int(state.step) == 3


def test_corrupt_metadata_raises(saved, tmp_path):
    d = _copy_tree(saved[0], tmp_path / "ck")
    meta_file = d / "6" / "meta" / "metadata"
    with open(meta_file, "w") as f:
        f.write('{"format": "eventvla_jax.train.checkpoint/1", "step": 6, "manif')
    before = _snapshot(d)
    ck = Checkpointer(d, read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match="step 6: metadata is unreadable"):
        ck.restore(template)
    ck.close()
    assert _snapshot(d) == before


def test_checksum_mismatch_raises(saved, tmp_path):
    d = _copy_tree(saved[0], tmp_path / "ck")
    meta_file = d / "6" / "meta" / "metadata"
    side = json.load(open(meta_file))
    i = [m["path"] for m in side["manifest"]].index("params/l2/kernel")
    side["manifest"][i]["checksum"] = (side["manifest"][i]["checksum"] + 1) % 2**32
    json.dump(side, open(meta_file, "w"))
    ck = Checkpointer(d, read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match="params/l2/kernel is corrupt"):
        ck.restore(template)
    ck.close()


def test_config_meta_and_structure_mismatch(saved):
    d, _ = saved
    before = _snapshot(d)
    ck = Checkpointer(d, read_only=True)
    _, template = _fresh()
    with pytest.raises(CheckpointError, match=r"training config mismatch .*lr: checkpoint=0.01, running=0.5"):
        ck.restore(template, train_config=CFG.replace(lr=0.5))
    with pytest.raises(CheckpointError, match="meta/config mismatch .*policy_config"):
        ck.restore(template, meta={**META, "policy_config": {"width": 16}})
    # another trainable filter: the params / rest split (and the optimiser state) differ
    _, other = init_train_state(StandIn(nnx.Rngs(0)), TX, nnx.Param, jax.random.key(0), MESH)
    with pytest.raises(CheckpointError, match="state structure mismatch"):
        ck.restore(other)
    ck.close()
    assert _snapshot(d) == before


def test_writer_validation(tmp_path):
    with pytest.raises(ValueError, match="keep and save_every"):
        Checkpointer(tmp_path / "x", keep=0)


def test_load_params_by_path_across_filters(saved, trained):
    """A state saved with one trainable split loads into a fresh model by module path."""
    d, _ = saved
    model = StandIn(nnx.Rngs(42))
    side = load_params(d, model)  # all nnx.Param (l1 from 'rest', l2 / LoRA from 'params')
    assert side["step"] == 6
    assert np.array_equal(np.asarray(model.l2.kernel[...]), _host(trained.params["l2"]["kernel"][...]))
    assert np.array_equal(np.asarray(model.l1.kernel[...]), _host(trained.rest["l1"]["kernel"][...]))
    assert int(model.calls[...]) == 0  # not a Param: untouched
    only = StandIn(nnx.Rngs(42))
    l1_before = np.array(only.l1.kernel[...])
    load_params(d, only, nnx.All(nnx.Param, nnx.PathContains("l2")), step=4)
    assert np.array_equal(np.asarray(only.l2.kernel[...]), _host(trained.params["l2"]["kernel"][...]))
    assert np.array_equal(np.asarray(only.l1.kernel[...]), l1_before)

    class Wider(nnx.Module):
        def __init__(self, rngs):
            self.l2 = nnx.Linear(8, 3, rngs=rngs)
            self.extra = nnx.Param(jnp.zeros(2))

    with pytest.raises(CheckpointError, match="l2/bias has shape"):
        load_params(d, Wider(nnx.Rngs(0)), nnx.PathContains("l2"))
    with pytest.raises(CheckpointError, match="model variable extra is not in the checkpoint"):
        load_params(d, Wider(nnx.Rngs(0)), nnx.PathContains("extra"))
