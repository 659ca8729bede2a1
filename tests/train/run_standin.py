"""Train the stand-in model with :func:`eventvla_jax.train.loop.train` (used by ``test_loop.py``).

``python -m tests.train.run_standin RUN_DIR --steps N --save-every M [--resume] [--die-after K]``

``--die-after K`` ends the process with ``os._exit(137)`` right after step ``K`` (0-based)
has been run and logged, without waiting for pending checkpoint writes or any other
cleanup -- what ``kill -9`` at that moment would do.
"""

from __future__ import annotations

import argparse
import os

from flax import nnx

from eventvla_jax.train.loop import train
from eventvla_jax.train.optim import TrainConfig

from .standin import TRAINABLE, StandIn, loss_fn, make_batch

BATCH = 8


def config(steps: int, save_every: int) -> TrainConfig:
    return TrainConfig(lr=1e-2, decay_step=5, decay_factor=0.5, clip_norm=1.0, batch_size=BATCH, num_steps=steps,
                       seed=3, save_every=save_every, keep=2, log_every=1000)


def batches(step, key):
    return make_batch(key, BATCH)


def run(run_dir, steps, save_every, resume=False, die_after=None, progress=False):
    def callback(s, m):
        if die_after is not None and s == die_after:
            os._exit(137)

    return train(StandIn(nnx.Rngs(0)), loss_fn, batches, config(steps, save_every), TRAINABLE, run_dir,
                 resume=resume, meta={"model": "standin"}, callback=callback, progress=progress)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--save-every", type=int, required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--die-after", type=int, default=None)
    a = ap.parse_args()
    run(a.run_dir, a.steps, a.save_every, a.resume, a.die_after)


if __name__ == "__main__":
    main()
