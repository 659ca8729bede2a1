"""Table 3's ΔLat column: latency of one jitted policy call per interface variant.

    python experiments/bench_latency.py --config small [--batch 1] [--iters 50] [--warmup 5]
        [--dtype bfloat16] [--variants none routed ...] [--json out.json]
    python experiments/bench_latency.py --config tiny --iters 5        # CPU smoke run

The timed function is the policy call of the closed-loop rollout
(``eventvla_jax.eval.rollout``, ``Rollout._run.plan``): ``nnx.merge(graphdef, params)(batch,
use_events=...)``, jitted with the parameters as an argument, on a batch laid out as the
rollout builds it (float32 images in [0, 1], proprio, ``max_text_len`` instruction tokens, the
``history_len``-frame event history; no events when the event pathway is off).  The rollout
inlines this call in its episode; here it is jitted alone, so the time excludes physics,
rendering and degradation.  One row per variant (the experiment's policy with ``fusion`` /
``queries`` replaced; ``routed_no_events`` is the routed model with ``use_events=False``,
"Ours w/o event"); median and 90th percentile over ``--iters`` calls after ``--warmup``
calls (the first call, which compiles, is not timed), and ΔLat = median - median of the
RGB-only row (``none``), in ms and in %.  Parameters are freshly initialised (latency does not
depend on their values); ``run_all.py`` times the trained checkpoints with :func:`measure`.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Optional, Sequence

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import nnx  # noqa: E402

import configs  # noqa: E402
from eventvla_jax.model import EventVLAPolicy, PolicyConfig, synthetic_batch  # noqa: E402
from eventvla_jax.eval.rollout import policy_actions  # noqa: E402

# name: (PolicyConfig overrides, use_events, Table 3 label)
VARIANTS = {
    "none": ({"fusion": "none", "aux": "none"}, True, "No event (RGB only)"),
    "routed": ({"fusion": "routed"}, True, "Query routing (ours)"),
    "unified": ({"fusion": "unified"}, True, "Unified enc."),
    "adapter": ({"fusion": "adapter"}, True, "RGB/event adapter"),
    "routed_no_events": ({"fusion": "routed"}, False, "Ours w/o event"),
    "no_common": ({"fusion": "routed", "queries": "no_common"}, True, "w/o common queries"),
    "no_event_queries": ({"fusion": "routed", "queries": "no_event"}, True, "w/o event queries"),
}
BASELINE = "none"


def policy_call(graphdef, use_events: bool):
    """``jit((params, batch) -> actions (B, K, 7) float32)``: the rollout's policy call (``rollout.policy_actions``)."""
    if not isinstance(use_events, bool):
        raise ValueError(f"use_events must be a bool, got {use_events!r}")

    @jax.jit
    def act(params, batch):
        return policy_actions(graphdef, params, batch, use_events)

    return act


def rollout_batch(cfg: PolicyConfig, batch: int, use_events: bool, seed: int = 0):
    """A random :class:`~eventvla_jax.model.Batch` of ``batch`` observations shaped like the rollout's."""
    if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
        raise ValueError(f"batch must be an int >= 1, got {batch!r}")
    b = synthetic_batch(cfg, jax.random.key(seed), batch, with_targets=False)
    if not (use_events and cfg.has_events):
        b = b.replace(events=None)
    return b


def _block(x):
    return jax.block_until_ready(x)


def measure(model: EventVLAPolicy, use_events: bool, *, batch: int = 1, iters: int = 50, warmup: int = 5,
            seed: int = 0) -> dict:
    """Time ``iters`` calls of :func:`policy_call` on ``model`` after ``warmup`` (+ 1 compile) calls.

    Returns ``{"median_ms", "p90_ms", "min_ms", "compile_s", "iters", "batch", "use_events"}``
    (wall-clock per call, host-synchronised with ``block_until_ready``)."""
    for name, v, lo in (("iters", iters, 1), ("warmup", warmup, 0)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    if not isinstance(model, EventVLAPolicy):
        raise ValueError(f"model must be an EventVLAPolicy, got {type(model).__name__}")
    graphdef, params = nnx.split(model)
    act = policy_call(graphdef, bool(use_events))
    b = rollout_batch(model.cfg, batch, bool(use_events), seed)
    t0 = time.perf_counter()
    out = _block(act(params, b))
    compile_s = time.perf_counter() - t0
    if out.shape != (batch, model.cfg.chunk_len, model.cfg.action_dim) or not bool(jnp.all(jnp.isfinite(out))):
        raise RuntimeError(f"policy call returned {out.shape} with non-finite values; expected finite "
                           f"{(batch, model.cfg.chunk_len, model.cfg.action_dim)}")
    for _ in range(warmup):
        _block(act(params, b))
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        _block(act(params, b))
        ts.append(time.perf_counter() - t0)
    ms = np.asarray(ts) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "min_ms": float(ms.min()),
            "compile_s": compile_s, "iters": iters, "batch": batch, "use_events": bool(use_events)}


def add_deltas(rows: list[dict], baseline: Optional[str]) -> list[dict]:
    """Set ``dlat_ms`` / ``dlat_pct`` of every row against the row named ``baseline`` (None if absent)."""
    base = next((r for r in rows if r["name"] == baseline), None)
    for r in rows:
        if base is None:
            r["dlat_ms"] = r["dlat_pct"] = None
        else:
            r["dlat_ms"] = r["median_ms"] - base["median_ms"]
            r["dlat_pct"] = 100.0 * (r["median_ms"] / base["median_ms"] - 1.0)
    return rows


def markdown(rows: Sequence[dict], baseline_label: str = "RGB only") -> str:
    """The latency rows as a Markdown table (ΔLat against ``baseline_label``)."""
    out = [f"| variant | latency (ms) | p90 (ms) | ΔLat vs {baseline_label} (ms) | ΔLat (%) |",
           "|---|---|---|---|---|"]
    for r in rows:
        d_ms = "—" if r["dlat_ms"] is None else f"{r['dlat_ms']:+.3f}"
        d_pct = "—" if r["dlat_pct"] is None else f"{r['dlat_pct']:+.1f} %"
        out.append(f"| {r['label']} | {r['median_ms']:.3f} | {r['p90_ms']:.3f} | {d_ms} | {d_pct} |")
    return "\n".join(out) + "\n"


def variant_config(base: PolicyConfig, name: str) -> tuple[PolicyConfig, bool, str]:
    """(PolicyConfig, use_events, label) of variant ``name`` built on ``base``."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid variants are {list(VARIANTS)}")
    over, use_events, label = VARIANTS[name]
    over = dict(over)
    if over.get("fusion") != "none" and base.aux == "none" and "aux" not in over:
        over["aux"] = "full"
    return base.replace(**over), use_events, label


def run(config: str, variants: Sequence[str], *, batch: int = 1, iters: int = 50, warmup: int = 5,
        dtype: Optional[str] = None, progress=sys.stderr) -> dict:
    """Time every variant of experiment config ``config``; returns the JSON document (see ``--json``)."""
    exp = configs.get(config)  # unknown -> ValueError listing the names
    base = exp.policy if dtype is None else exp.policy.replace(dtype=dtype)  # bad dtype -> ValueError
    variants = list(variants)
    if not variants or len(set(variants)) != len(variants):
        raise ValueError(f"variants must be a non-empty list of distinct names, got {variants}")
    built = [(v,) + variant_config(base, v) for v in variants]  # every name checked before any timing
    for name, v, lo in (("batch", batch, 1), ("iters", iters, 1), ("warmup", warmup, 0)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"--{name} must be an int >= {lo}, got {v!r}")
    rows = []
    for name, cfg, use_events, label in built:
        model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
        r = measure(model, use_events, batch=batch, iters=iters, warmup=warmup)
        rows.append({"name": name, "label": label, "fusion": cfg.fusion, "queries": cfg.queries, **r})
        if progress is not None:
            print(f"[bench_latency] {name}: {r['median_ms']:.3f} ms (compile {r['compile_s']:.1f} s)", file=progress,
                  flush=True)
    add_deltas(rows, BASELINE)
    dev = jax.devices()[0]
    return {"config": config, "device": dev.device_kind, "platform": dev.platform, "jax": jax.__version__,
            "dtype": base.dtype, "batch": batch, "iters": iters, "warmup": warmup, "rows": rows}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="small", help=f"experiment config, one of {list(configs.names())}")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--dtype", default=None, help="compute dtype (default: the config's)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help=f"subset of {list(VARIANTS)}")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    a = ap.parse_args(argv)
    doc = run(a.config, a.variants, batch=a.batch, iters=a.iters, warmup=a.warmup, dtype=a.dtype)
    print(f"\n## Policy-call latency (Table 3 ΔLat) — config {a.config}, {doc['device']} ({doc['platform']}), "
          f"jax {doc['jax']}, {doc['dtype']}, batch {a.batch}, median of {a.iters} calls\n")
    print(markdown(doc["rows"]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)
    return doc


if __name__ == "__main__":
    main()
