"""Train-loop overhead: milliseconds per optimiser step of the library's train loop against the bare jitted step.

The same stage-3 step (``train_eventvla`` trainables, the ``--config`` experiment's policy with ``--set`` on top,
the stage loss of ``train.stages`` with its augmentation and event-path dropout, one synthetic batch of
``--batch`` samples kept on the device) run ``--steps`` times in three ways, side by side in one run:

  (a) bare: the jitted, donated step dispatched back to back, one sync at the end -- the device's own rate;
  (b) fetch every step: the same, with the step's metrics fetched to the host after each step (what any loop
      that logs or checks every step waits for: the host cannot queue the next step ahead);
  (c) the library loop, ``eventvla_jax.train.loop.train``: metrics fetched, a JSON line written and the
      progress bar updated every step, the batch through its prefetch thread, checkpoints at the end only;
      its time per step is the median step-to-step difference of its own metrics log after ``--warmup`` steps;

and the roofline: the step's model FLOPs (``model.flops.train_flops``) at the bf16 matmul rate measured in the
same run.  (c) / (a) is what the loop costs over the device; (b) / (a) how much of that is the per-step fetch.
Batch sources (host loader vs device gather) are timed apart, by ``experiments/bench_batches.py``.

    python experiments/bench_train_loop.py --config tiny --set policy.image_size=64 --set policy.width=128 \\
        --set policy.use_wrist=true --set policy.event_camera=wrist --batch 64 --steps 200       # GPU
    python experiments/bench_train_loop.py --config tiny --batch 2 --steps 4 --warmup 1           # CPU smoke
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax
from flax import nnx

import configs
from eventvla_jax.model import EventVLAPolicy, synthetic_batch, trainable_filter
from eventvla_jax.model.flops import matmul_ceiling, train_flops
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides
from eventvla_jax.train import loop as loop_lib
from eventvla_jax.train.optim import lr_schedule, make_optimizer
from eventvla_jax.train.stages import policy_loss
from eventvla_jax.train.step import init_train_state, make_mesh, make_train_step, shard_batch

VARIANTS = ("bare", "fetch every step", "library loop")


def parse_args(argv=None) -> argparse.Namespace:
    """Parse and check every argument before anything compiles; adds ``exp`` (the experiment config)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="tiny", help=f"experiment preset, one of {configs.names('experiment')}")
    ap.add_argument("--batch", type=int, default=64, help="samples per step")
    ap.add_argument("--steps", type=int, default=200, help="timed steps per variant")
    ap.add_argument("--warmup", type=int, default=10, help="steps run before timing (compile included)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    add_set_argument(ap, help="override a field of the experiment config: SECTION.FIELD=VALUE (e.g. "
                              "policy.image_size=64), VALUE read as JSON or else a string; repeatable")
    a = ap.parse_args(argv)
    for name, v, lo in (("--batch", a.batch, 1), ("--steps", a.steps, 2), ("--warmup", a.warmup, 1)):
        if v < lo:
            raise SystemExit(f"{name} must be >= {lo}, got {v}")
    try:
        a.exp = apply_experiment_overrides(configs.get(a.config), a.sets)
    except ValueError as e:
        raise SystemExit(str(e))
    return a


def measure(a: argparse.Namespace) -> dict:
    """The rows of the three variants and the roofline (ms per step)."""
    pol = a.exp.policy
    tcfg = a.exp.train.replace(batch_size=a.batch, num_steps=a.warmup + a.steps, save_every=10 ** 9, eval_every=0,
                               log_every=10 ** 9, keep=1)
    loss_fn = policy_loss(pol, use_events=True, tcfg=tcfg)
    filt = trainable_filter("train_eventvla")
    mesh = make_mesh()
    batch = shard_batch(jax.jit(synthetic_batch, static_argnums=(0, 2))(pol, jax.random.key(1), a.batch), mesh)
    tx = make_optimizer(tcfg)
    graphdef, state = init_train_state(EventVLAPolicy(pol, rngs=nnx.Rngs(0)), tx, filt, jax.random.key(0), mesh)
    step = make_train_step(graphdef, loss_fn, tx, filt, mesh, lr_fn=lr_schedule(tcfg), with_key=True)
    t0 = time.perf_counter()
    for _ in range(a.warmup):
        state, m = step(state, batch)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    rows = []
    t0 = time.perf_counter()
    for _ in range(a.steps):
        state, m = step(state, batch)
    jax.block_until_ready(m)
    rows.append({"variant": VARIANTS[0], "ms_per_step": (time.perf_counter() - t0) / a.steps * 1e3})
    t0 = time.perf_counter()
    for _ in range(a.steps):
        state, m = step(state, batch)
        jax.device_get(m)
    rows.append({"variant": VARIANTS[1], "ms_per_step": (time.perf_counter() - t0) / a.steps * 1e3})
    print(f"  bare {rows[0]['ms_per_step']:.2f} ms, fetch every step {rows[1]['ms_per_step']:.2f} ms per step",
          file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        loop_lib.train(EventVLAPolicy(pol, rngs=nnx.Rngs(0)), loss_fn, lambda s, key: batch, tcfg, filt, tmp,
                       with_key=True, progress=False, name="bench")
        times = [json.loads(line)["time"] for line in open(Path(tmp) / "metrics.jsonl")
                 if json.loads(line).get("kind") == "train"]
    diffs = [t1 - t0_ for t0_, t1 in zip(times[a.warmup:], times[a.warmup + 1:])]
    rows.append({"variant": VARIANTS[2], "ms_per_step": statistics.median(diffs) * 1e3})
    flops = float(train_flops(pol, a.batch))
    rate = matmul_ceiling()
    for r in rows:
        r["steps_per_s"] = 1e3 / r["ms_per_step"]
        r["x_bare"] = r["ms_per_step"] / rows[0]["ms_per_step"]
    return {"rows": rows, "roofline_ms": flops / rate * 1e3, "flops_per_step": flops, "matmul_flop_s": rate,
            "compile_s": compile_s, "device": jax.devices()[0].device_kind, "jax": jax.__version__,
            "settings": {"config": a.config, "sets": list(a.sets), "batch": a.batch, "steps": a.steps,
                         "warmup": a.warmup}}


def format_table(res: dict) -> str:
    s = res["settings"]
    head = (f"## Train loop vs bare step -- {res['device']}, jax {res['jax']}, experiment {s['config']}"
            + (f" ({', '.join(s['sets'])})" if s["sets"] else "") + f", batch {s['batch']}, {s['steps']} steps each")
    out = [head, "", "| variant | ms / step | steps/s | x bare |", "|---|---|---|---|"]
    for r in res["rows"]:
        out.append(f"| {r['variant']} | {r['ms_per_step']:.2f} | {r['steps_per_s']:,.0f} | {r['x_bare']:.2f}x |")
    out.append(f"| roofline ({res['flops_per_step'] / 1e9:.1f} GFLOP at {res['matmul_flop_s'] / 1e12:.3g} TFLOP/s "
               f"bf16) | {res['roofline_ms']:.3f} | {1e3 / res['roofline_ms']:,.0f} | "
               f"{res['roofline_ms'] / res['rows'][0]['ms_per_step']:.2f}x |")
    out.append(f"\nCompile and {s['warmup']} warm-up steps: {res['compile_s']:.1f} s.")
    return "\n".join(out)


def main(argv=None) -> dict:
    a = parse_args(argv)
    res = measure(a)
    print(format_table(res))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
