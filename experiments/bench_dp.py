"""Data-parallel scaling of the Event-VLA train step: 1, 2, 4, 8 devices, same global batch.

For every device count n in ``--devices`` (those above the visible count are skipped, with a
note), the ``--config`` experiment preset's policy (``configs.get``; ``--set policy.FIELD=VALUE``
changes a field of it, fusion and ``--dtype`` apply on top; stage ``train_eventvla``: LoRA + new
modules trainable, fusion routed) is initialised from the same key, and ``--steps`` train steps
run on the same sequence of synthetic batches of ``--global-batch`` samples, split over an n-device ``("data",)`` mesh
(``train.step.make_mesh`` / ``shard_batch``; parameters replicated).  Printed per n: the
per-device batch, the median step time over the steps after the first ``--warmup`` (the first
step compiles), samples/s, the scaling efficiency ``samples/s(n) / (n * samples/s(1))`` (against
the smallest n run), and the largest absolute and relative loss difference to that run over
all steps (data parallelism changes only the order of the gradient reductions, so the curves
agree to rounding; bf16 rounds more than float32).

    python experiments/bench_dp.py --config small --global-batch 64 --steps 30            # GPUs
    XLA_FLAGS=--xla_force_host_platform_device_count=8 JAX_PLATFORMS=cpu \\
        python experiments/bench_dp.py --config tiny --global-batch 8 --steps 4 --warmup 1 # CPU check
    python experiments/bench_dp.py --config small --set policy.lora_rank=8     # a field of the preset's policy

Bad input (a global batch not divisible by a device count, steps <= warmup, an unknown preset or field)
raises before anything compiles.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np
from flax import nnx

import configs
from eventvla_jax.model import EventVLAPolicy, PolicyConfig, synthetic_batch, trainable_filter
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides
from eventvla_jax.train.losses import compute_loss
from eventvla_jax.train.optim import TrainConfig, make_optimizer
from eventvla_jax.train.step import init_train_state, make_mesh, make_train_step, shard_batch


def policy_config(args) -> PolicyConfig:
    """The ``--config`` preset's policy with the ``--set`` items applied (ValueError for a bad one), before this
    script's own fusion and dtype."""
    if args.config not in configs.names():
        raise ValueError(f"unknown --config {args.config!r}; expected one of {list(configs.names())}")
    return apply_experiment_overrides(configs.get(args.config), args.sets).policy


def run_on(n: int, policy: PolicyConfig, global_batch: int, steps: int, warmup: int, dtype: str,
           seed: int = 0) -> dict:
    """``steps`` train steps of ``policy`` (fusion routed, ``dtype``) on the first ``n`` devices; returns losses
    (per step), step times (s)."""
    cfg = policy.replace(fusion="routed", dtype=dtype)
    model = EventVLAPolicy(cfg, rngs=nnx.Rngs(seed))
    tx = make_optimizer(TrainConfig(batch_size=global_batch))
    filt = trainable_filter("train_eventvla")
    mesh = make_mesh(jax.devices()[:n])
    graphdef, state = init_train_state(model, tx, filt, jax.random.key(seed), mesh)

    def loss_fn(m, b, s):
        return compute_loss(m, b, s, cfg)

    step = make_train_step(graphdef, loss_fn, tx, filt, mesh)
    make = jax.jit(synthetic_batch, static_argnums=(0, 2))
    # the same batches for every n: made on the default device, then split over the mesh
    batches = [make(cfg, jax.random.key(1000 + s), global_batch) for s in range(steps)]
    losses, times = [], []
    for s in range(steps):
        b = shard_batch(batches[s], mesh)
        jax.block_until_ready(b)
        t0 = time.perf_counter()
        state, m = step(state, b)
        loss = float(m["loss"])  # host sync: the step is done
        times.append(time.perf_counter() - t0)
        if not bool(m["finite"]):
            raise RuntimeError(f"{n} devices: non-finite loss or gradient at step {s}")
        losses.append(loss)
    dt = statistics.median(times[warmup:])
    return {"devices": n, "per_device_batch": global_batch // n, "step_ms": dt * 1e3,
            "samples_s": global_batch / dt, "compile_s": times[0], "losses": losses}


def compare(rows: list) -> list:
    """Add scaling efficiency and loss differences against the first (fewest-device) row."""
    ref = rows[0]
    l0 = np.asarray(ref["losses"], np.float64)
    for r in rows:
        li = np.asarray(r["losses"], np.float64)
        r["efficiency"] = r["samples_s"] / (r["devices"] / ref["devices"] * ref["samples_s"])
        r["max_abs_loss_diff"] = float(np.max(np.abs(li - l0)))
        r["max_rel_loss_diff"] = float(np.max(np.abs(li - l0) / np.maximum(np.abs(l0), 1e-12)))
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="small",
                    help=f"experiment preset whose policy is trained, one of {list(configs.names())}")
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--global-batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3, help="steps (compile included) left out of the timing")
    ap.add_argument("--dtype", default="bfloat16", choices=["float32", "bfloat16"])
    ap.add_argument("--json", type=Path, default=None)
    add_set_argument(ap, help="override a field of the --config preset's policy: policy.FIELD=VALUE, VALUE read "
                              "as JSON or else a string; repeatable (fusion and dtype are this script's)")
    a = ap.parse_args(argv)
    policy = policy_config(a)
    if a.warmup < 1 or a.steps <= a.warmup:
        raise ValueError(f"need --steps > --warmup >= 1 (the first step compiles), got {a.steps}, {a.warmup}")
    if any(n < 1 for n in a.devices):
        raise ValueError(f"--devices must be >= 1, got {a.devices}")
    avail = len(jax.devices())
    counts = sorted({n for n in a.devices if n <= avail})
    skipped = sorted({n for n in a.devices if n > avail})
    if not counts:
        raise ValueError(f"none of --devices {a.devices} fits the {avail} visible device(s)")
    bad = [n for n in counts if a.global_batch % n]
    if bad:
        raise ValueError(f"--global-batch {a.global_batch} is not divisible by device count(s) {bad}")
    rows = []
    for n in counts:
        rows.append(run_on(n, policy, a.global_batch, a.steps, a.warmup, a.dtype))
        r = rows[-1]
        print(f"  {n} device(s): {r['step_ms']:.2f} ms/step, {r['samples_s']:,.0f} samples/s "
              f"(first step {r['compile_s']:.1f} s)", file=sys.stderr, flush=True)
    compare(rows)
    dev = jax.devices()[0].device_kind
    print(f"\n## Data-parallel train step — {avail} x {dev}, jax {jax.__version__}, size {a.config}"
          + "".join(f" --set {x}" for x in a.sets) + f", {a.dtype}, "
          f"global batch {a.global_batch}, {a.steps} steps (median of the last {a.steps - a.warmup})\n")
    if skipped:
        print(f"skipped (not visible): {skipped} devices\n")
    print("| devices | batch / device | step (ms) | samples/s | scaling efficiency | max loss diff (abs, rel) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['devices']} | {r['per_device_batch']} | {r['step_ms']:.2f} | {r['samples_s']:,.0f} | "
              f"{r['efficiency'] * 100:.1f} % | {r['max_abs_loss_diff']:.2e}, {r['max_rel_loss_diff']:.2e} |")
    out = {"device": dev, "visible": avail, "config": a.config, "dtype": a.dtype, "global_batch": a.global_batch,
           "steps": a.steps, "warmup": a.warmup, "skipped": skipped, "rows": rows}
    if a.sets:
        out["sets"] = list(a.sets)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
