"""Policy speed: train-step throughput / MFU and per-interface inference latency.

(a) Train step (the library's jitted, donated ``make_train_step``, stage
    ``train_eventvla``: LoRA + new modules trainable) at batch ``--batch`` for the
    policies of the ``--sizes`` experiment presets (``configs.get``; ``paper`` is the
    base model), bf16 compute with f32 master weights: samples/s, and model
    FLOP utilisation = XLA's FLOP count of the compiled step / time / the bf16
    matmul ceiling measured in the same run (an 8192^3 matmul), also against
    the vendor peak when the card is known.
(b) Inference latency per interface (``fusion`` none / routed / unified /
    adapter, and routed with ``queries`` no_common / no_event) at batch 1:
    median of ``--calls`` jitted calls after warm-up, printed as the paper's
    Table 3 with dLat relative to ``none``.

``--set policy.FIELD=VALUE`` (repeatable) changes a field of every preset's policy, as in run_all.py;
the variants above (fusion, queries, dtype, attention core, event head) apply on top.

    python experiments/bench_model.py                       # small + paper (the base model; GPU)
    python experiments/bench_model.py --sizes tiny --calls 20 --steps 3   # CPU smoke run
    python experiments/bench_model.py --breakdown --sizes small paper   # where the step time goes
    python experiments/bench_model.py --sizes small --set policy.image_size=64 --no-latency  # another policy

FLOPs: model FLOPs from the analytic count of :mod:`eventvla_jax.model.flops` (every matmul,
attention product and convolution; 3 x forward for a train step, the usual MFU convention;
it matches XLA's CPU count of the lowered forward within 1 %).  XLA's count of the compiled
GPU executable is not used: it leaves out the cuBLAS / cuDNN custom calls (it reported
0.4-0.5 TFLOP for a base step of ~4.7 TFLOP), and the lowered-HLO count is empty on the GPU.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import nnx

import configs
from eventvla_jax.model import EventVLAPolicy, synthetic_batch, trainable_filter
from eventvla_jax.model.config import ATTENTION_IMPLS
from eventvla_jax.model.flops import forward_flops, matmul_ceiling, train_flops
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides
from eventvla_jax.train.losses import compute_loss
from eventvla_jax.train.optim import TrainConfig, make_optimizer
from eventvla_jax.train.step import init_train_state, make_mesh, make_train_step, shard_batch

VENDOR_BF16_DENSE = {"H100": 989e12, "H200": 989e12}  # SXM dense bf16, FLOP/s


def block(tree):
    jax.tree.map(lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree)


def time_call(fn, args, repeats, donate_first=False):
    """Median seconds of ``fn(*args)`` after 2 warm-up calls; with ``donate_first`` the first
    output replaces the first argument (a donated train state)."""
    out = fn(*args)
    block(out)
    ts = []
    for i in range(repeats + 2):
        t0 = time.perf_counter()
        out = fn(*args)
        block(out)
        if i >= 2:
            ts.append(time.perf_counter() - t0)
        if donate_first:
            args = (out[0],) + tuple(args[1:])
    return statistics.median(ts), args


def policy_configs(names, sets=()) -> dict:
    """``{name: the experiment preset's policy with the --set items applied}`` (ValueError for a bad name or item)."""
    return {n: apply_experiment_overrides(configs.get(n), sets).policy for n in dict.fromkeys(names)}


def bench_train(size, policy, batch_size, steps, dtype, **overrides):
    """Train-step row of ``policy`` (preset ``size``) with fusion routed, ``dtype`` and ``overrides`` on top."""
    cfg = policy.replace(**{"fusion": "routed", "dtype": dtype, **overrides})
    model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
    tcfg = TrainConfig(batch_size=batch_size)
    tx = make_optimizer(tcfg)
    filt = trainable_filter("train_eventvla")
    mesh = make_mesh()
    graphdef, state = init_train_state(model, tx, filt, jax.random.key(0), mesh)

    def loss_fn(m, b, s):
        return compute_loss(m, b, s, cfg)

    step = make_train_step(graphdef, loss_fn, tx, filt, mesh)
    batch = shard_batch(jax.jit(synthetic_batch, static_argnums=(0, 2))(cfg, jax.random.key(1), batch_size), mesh)
    t0 = time.perf_counter()
    flops = float(train_flops(cfg, batch_size))
    state, m = step(state, batch)
    block(m)
    compile_s = time.perf_counter() - t0
    first_loss = float(m["loss"])  # same init, same batch: the attention cores must agree on it
    for _ in range(2):
        state, m = step(state, batch)
    block(m)
    t0 = time.perf_counter()
    for _ in range(steps):
        state, m = step(state, batch)
    block(m)
    dt = (time.perf_counter() - t0) / steps
    n_params = sum(x.size for x in jax.tree.leaves(nnx.state(model, nnx.Param)))
    return {"size": size, "dtype": dtype, "batch": batch_size, "params_M": n_params / 1e6, "step_ms": dt * 1e3,
            "variant": ", ".join(f"{k}={v}" for k, v in overrides.items()) or "default",
            "samples_s": batch_size / dt, "flops_step": flops, "compile_s": compile_s,
            "loss": float(m["loss"]), "first_loss": first_loss, "finite": bool(m["finite"])}


def bench_breakdown(size, policy, batch_size, repeats, dtype):
    """Where the train step's time goes: whole steps of three variants (the size's default, the
    ConvTranspose event head, no event head), then the event head alone (forward + backward) with
    each upsampler."""
    rows = []
    variants = [dict(), dict(event_head_upsample="deconv", event_head_final_scale=1), dict(aux="none")]
    for ov in variants:
        r = bench_train(size, policy, batch_size, repeats, dtype, **ov)
        rows.append({"what": "train step " + r["variant"], "ms": r["step_ms"], "flops": r["flops_step"]})
        print(f"  {size} {rows[-1]['what']}: {r['step_ms']:.2f} ms", flush=True)
    for up, fs in (("deconv", 1), ("subpixel", 1), ("subpixel", 4)):
        cfg = policy.replace(fusion="routed", dtype=dtype, event_head_upsample=up, event_head_final_scale=fs)
        model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
        graphdef, params = nnx.split(model)
        batch = jax.jit(synthetic_batch, static_argnums=(0, 2))(cfg, jax.random.key(1), batch_size)
        # the event head alone on the routed tokens of this batch (forward + backward)
        feats = jax.jit(lambda p, b: nnx.merge(graphdef, p).features(b, use_events=True))(params, batch)
        actions = jnp.zeros((batch_size, cfg.chunk_len, cfg.action_dim), jnp.float32)
        head_def, head_params = nnx.split(model.event_head)

        @jax.jit
        def head_fb(hp, z_evt, actions, target):
            def f(hp):
                pred = nnx.merge(head_def, hp)(z_evt, actions)
                return jnp.mean(jnp.abs(pred - target))
            return jax.value_and_grad(f)(hp)

        t, _ = time_call(head_fb, (head_params, feats.z_evt, actions, batch.future_prei), repeats)
        rows.append({"what": f"event head alone, fwd + bwd ({up}, final scale {fs})", "ms": t * 1e3,
                     "flops": 3.0 * forward_flops(cfg, batch_size)["event_head"]})
        print(f"  {size} {rows[-1]['what']}: {t * 1e3:.2f} ms", flush=True)
    return rows


LATENCY_VARIANTS = (("none", "full"), ("routed", "full"), ("unified", "full"), ("adapter", "full"),
                    ("routed", "no_common"), ("routed", "no_event"))


def latency_config(policy, fusion, queries, dtype):
    """``policy`` as one interface of the latency table: ``fusion``, ``queries`` and ``dtype`` on top (fusion
    ``none``, RGB only, has no event head: aux ``none``)."""
    no_aux = {"aux": "none"} if fusion == "none" else {}
    return policy.replace(fusion=fusion, queries=queries, dtype=dtype, **no_aux)


def bench_latency(policy, calls, dtype):
    rows = []
    for fusion, queries in LATENCY_VARIANTS:
        cfg = latency_config(policy, fusion, queries, dtype)
        model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
        graphdef, params = nnx.split(model)
        batch = jax.jit(synthetic_batch, static_argnums=(0, 2), static_argnames=("with_targets",))(
            cfg, jax.random.key(2), 1, with_targets=False)
        use_events = fusion != "none"

        @jax.jit
        def act(params, batch):
            return nnx.merge(graphdef, params)(batch, use_events=use_events, deterministic=True).actions

        for _ in range(5):
            act(params, batch).block_until_ready()
        ts = []
        for _ in range(calls):
            t0 = time.perf_counter()
            act(params, batch).block_until_ready()
            ts.append(time.perf_counter() - t0)
        rows.append({"fusion": fusion, "queries": queries, "latency_ms": statistics.median(ts) * 1e3,
                     "p90_ms": sorted(ts)[int(0.9 * (len(ts) - 1))] * 1e3})
    base = rows[0]["latency_ms"]
    for r in rows:
        r["dlat_pct"] = 100 * (r["latency_ms"] / base - 1)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", default=["small", "paper"],
                    help=f"experiment presets whose policies are timed, of {list(configs.names())}")
    ap.add_argument("--latency-size", default=None,
                    help="preset for the Table 3 latency rows (default: last of --sizes)")
    ap.add_argument("--batch", type=int, nargs="+", default=[64], help="train-step batch size(s)")
    ap.add_argument("--attention", nargs="+", default=["einsum"], choices=list(ATTENTION_IMPLS),
                    help="attention core(s) of the train-step rows (cudnn: fused kernel, GPU + bf16 only)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--dtype", default="bfloat16")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-latency", action="store_true", help="train-step table only")
    ap.add_argument("--breakdown", action="store_true", help="time variants and pieces of the step instead")
    add_set_argument(ap, help="override a field of every preset's policy: policy.FIELD=VALUE, VALUE read as JSON "
                              "or else a string; repeatable (the timed variants apply on top)")
    a = ap.parse_args(argv)
    try:
        policies = policy_configs(a.sizes + [a.latency_size or a.sizes[-1]], a.sets)
    except ValueError as e:
        ap.error(str(e))
    note = "".join(f", --set {x}" for x in a.sets)  # in the headers and (as "sets") the JSON, when given
    sets = {"sets": list(a.sets)} if a.sets else {}
    dev = jax.devices()[0]
    kind = dev.device_kind
    ceiling = matmul_ceiling()
    vendor = next((v for k, v in VENDOR_BF16_DENSE.items() if k in kind), None)
    if a.breakdown:
        out = {}
        for size in a.sizes:
            rows = bench_breakdown(size, policies[size], a.batch[0], a.steps, a.dtype)
            out[size] = rows
            print(f"\n## Train-step breakdown — {kind}, size {size}{note}, batch {a.batch[0]}, {a.dtype}\n")
            print(f"bf16 matmul ceiling measured here: {ceiling / 1e12:.0f} TFLOP/s\n")
            print("| what | ms | GFLOP (lowered HLO) | TFLOP/s | % of ceiling |")
            print("|---|---|---|---|---|")
            for r in rows:
                f = r["flops"] or 0.0
                print(f"| {r['what']} | {r['ms']:.2f} | {f / 1e9:,.1f} | {f / (r['ms'] / 1e3) / 1e12:.1f} | "
                      f"{100 * f / (r['ms'] / 1e3) / ceiling:.1f} % |")
            sys.stdout.flush()
        if a.json:
            a.json.write_text(json.dumps({"device": kind, "ceiling": ceiling, "breakdown": out, **sets}, indent=1))
        return
    train_rows = []
    for s in a.sizes:
        for b in a.batch:
            for impl in a.attention:
                ov = {} if impl == "einsum" else {"attention_impl": impl}
                try:
                    train_rows.append(bench_train(s, policies[s], b, a.steps, a.dtype, **ov))
                except Exception as e:  # one variant the card cannot run must not cost the others' rows
                    print(f"  {s} batch {b} attention {impl}: failed: {type(e).__name__}: {e}"[:600], flush=True)
                    continue
                r = train_rows[-1]
                print(f"  {s} batch {b} attention {impl}: {r['step_ms']:.2f} ms, first-step loss {r['first_loss']:.5f}, last {r['loss']:.5f}", flush=True)

    print(f"\n## Train step — {kind}, jax {jax.__version__}, {a.dtype} compute / f32 master weights, stage train_eventvla{note}\n")
    print(f"bf16 matmul ceiling measured here: {ceiling / 1e12:.0f} TFLOP/s" + (f" (vendor dense peak {vendor / 1e12:.0f})" if vendor else ""))
    print("\n| size | params | batch | variant | step (ms) | samples/s | GFLOP/step (model) | MFU vs measured | MFU vs vendor | "
          "first-step loss | compile (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in train_rows:
        f = r["flops_step"]
        mfu = f"{100 * f / (r['step_ms'] / 1e3) / ceiling:.1f} %" if f else "—"
        mfu_v = f"{100 * f / (r['step_ms'] / 1e3) / vendor:.1f} %" if (f and vendor) else "—"
        print(f"| {r['size']} | {r['params_M']:.1f} M | {r['batch']} | {r['variant']} | {r['step_ms']:.2f} | "
              f"{r['samples_s']:,.0f} | {(f or 0) / 1e9:,.1f} | {mfu} | {mfu_v} | {r['first_loss']:.5f} | "
              f"{r['compile_s']:.1f} |")
    sys.stdout.flush()
    if a.no_latency:
        if a.json:
            a.json.write_text(json.dumps({"device": kind, "ceiling": ceiling, "train": train_rows, **sets}, indent=1))
        return
    size = a.latency_size or a.sizes[-1]
    lat_rows = bench_latency(policies[size], a.calls, a.dtype)
    print(f"\n## Inference latency (Table 3 analogue) — size {size}{note}, batch 1, median of {a.calls} jitted calls\n")
    print("| fusion | queries | latency (ms) | p90 (ms) | dLat vs none |")
    print("|---|---|---|---|---|")
    for r in lat_rows:
        print(f"| {r['fusion']} | {r['queries']} | {r['latency_ms']:.3f} | {r['p90_ms']:.3f} | {r['dlat_pct']:+.1f} % |")
    if a.json:
        a.json.write_text(json.dumps({"device": kind, "ceiling": ceiling, "train": train_rows, "latency": lat_rows, **sets}, indent=1))


if __name__ == "__main__":
    main()
