"""Run as ``XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m tests.train.sharded_check``.

Trains the stand-in model for a few steps on a 1-device mesh and on the 4-device data mesh
from the same initial state and batches; prints one JSON line with the largest loss /
parameter differences and facts about the shardings (read by ``test_step.py``).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from eventvla_jax.train.optim import TrainConfig, make_optimizer
from eventvla_jax.train.step import init_train_state, make_mesh, make_train_step, shard_batch

from .standin import TRAINABLE, StandIn, loss_fn, make_batch


def run(mesh, steps=4, batch_size=16):
    cfg = TrainConfig(lr=1e-2, clip_norm=1.0, batch_size=batch_size)
    tx = make_optimizer(cfg)
    graphdef, state = init_train_state(StandIn(nnx.Rngs(0)), tx, TRAINABLE, jax.random.key(0), mesh)
    step = make_train_step(graphdef, loss_fn, tx, TRAINABLE, mesh)
    losses, info = [], {}
    for s in range(steps):
        batch = shard_batch(make_batch(jax.random.key(100 + s), batch_size), mesh)
        info["batch_shards"] = len(batch["x"].sharding.device_set)
        info["batch_spec"] = str(batch["x"].sharding.spec)
        state, m = step(state, batch)
        losses.append(float(m["loss"]))
    kernel = state.params["l2"]["kernel"][...]
    info["params_replicated"] = bool(kernel.sharding.is_fully_replicated) and len(kernel.sharding.device_set) == \
        mesh.devices.size
    return losses, [np.asarray(x) for x in jax.tree.leaves(state.params)], info


def main():
    devices = jax.devices()
    single, p_single, _ = run(make_mesh(devices[:1]))
    multi, p_multi, info = run(make_mesh(devices))
    try:
        shard_batch(make_batch(jax.random.key(0), 6), make_mesh(devices))
        err = ""
    except ValueError as e:
        err = str(e)
    print(json.dumps({
        "n_devices": len(devices),
        "max_loss_diff": float(np.max(np.abs(np.array(single) - np.array(multi)))),
        "max_param_diff": float(max(np.max(np.abs(a - b)) for a, b in zip(p_single, p_multi))),
        "batch_shards": info["batch_shards"],
        "params_replicated": info["params_replicated"],
        "indivisible_error": err,
        "dtype": str(jnp.asarray(p_multi[0]).dtype),
    }))


if __name__ == "__main__":
    main()
