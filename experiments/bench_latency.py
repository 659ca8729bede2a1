"""Table 3's ΔLat column: latency of the policy call per interface variant, three ways.

    python experiments/bench_latency.py --config small [--batch 1] [--iters 50] [--warmup 5]
        [--dtype bfloat16] [--variants none routed ...] [--modes host fast scan] [--scan-repeats 5]
        [--json out.json]
    python experiments/bench_latency.py --config tiny --iters 5        # CPU smoke run

The timed computation is the policy call of the closed-loop rollout
(``eventvla_jax.eval.rollout``, ``Rollout._run.plan``): ``policy_actions(graphdef, params, batch,
use_events)`` = ``nnx.merge(graphdef, params)(batch, use_events=...).actions`` as float32, on a
batch laid out as the rollout builds it (float32 images in [0, 1], proprio, ``max_text_len``
instruction tokens, the ``history_len``-frame event history; no events when the event pathway is
off).  Physics, rendering and degradation are excluded.  Columns (``--modes``):

* ``host`` -- the call jitted alone with the parameters as an ``nnx.State`` argument, called
  from Python, ``block_until_ready`` after every call: wall time per call, median / p90 over
  ``--iters`` calls after ``--warmup`` calls (the compiling first call is not timed).  At batch 1
  this is launch/dispatch-bound: it includes Python-side flattening of the state's hundreds of
  leaves and the per-call dispatch, not only device time (keys ``median_ms``, ``p90_ms``, ...).
* ``fast`` -- the same, through :func:`eventvla_jax.eval.inference.make_policy_fn`: parameters
  flattened once, a jitted function of the flat leaf list, shape/dtype checks of the batch
  included; what a real-robot loop calling the policy from Python pays (``fast_*``).
* ``scan`` -- the per-call device latency as inside a rollout, where the call is inlined in the
  episode's ``lax.scan`` and no host dispatch happens per call: ``--iters`` serially dependent
  calls in one jitted ``lax.scan`` (:func:`eventvla_jax.eval.inference.make_chained_fn`; each
  call's input is the previous one's moved by ``0 * mean(actions)``, the zero a runtime
  argument, so nothing is folded or hoisted), wall time of the whole scan / ``--iters``, after
  one warm-up scan; median over ``--scan-repeats`` scans (``scan_ms``; it still contains one
  dispatch per scan, amortised over the calls, and the tiny perturbation kernels).

ΔLat = median - median of the RGB-only row (``none``), in ms and %, for every column.
``kernels`` counts the top-level fusion / custom-call / other instructions of the ENTRY
computation of the compiled HLO of the call (``jitted.lower(...).compile().as_text()``): at
batch 1 every launch costs a few microseconds, which explains most launch-bound differences.
One row per variant (the experiment's policy with ``fusion`` / ``queries`` replaced;
``routed_no_events`` is the routed model with ``use_events=False``, "Ours w/o event").
Parameters are freshly initialised (latency does not depend on their values); ``run_all.py``
times the trained checkpoints with :func:`measure`.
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
from eventvla_jax.model import EventVLAPolicy, PolicyConfig, merge_lora, synthetic_batch  # noqa: E402
from eventvla_jax.eval import inference  # noqa: E402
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


MODES = ("host", "fast", "scan")
# mode: (key of its per-call median, column title)
MODE_KEYS = {"host": ("median_ms", "host (ms)"), "fast": ("fast_median_ms", "fast (ms)"),
             "scan": ("scan_ms", "in-scan (ms/call)")}
_DELTA = {"median_ms": ("dlat_ms", "dlat_pct"), "fast_median_ms": ("fast_dlat_ms", "fast_dlat_pct"),
          "scan_ms": ("scan_dlat_ms", "scan_dlat_pct")}


def check_modes(modes) -> tuple[str, ...]:
    """``modes`` as a tuple of distinct names of :data:`MODES` (ValueError otherwise)."""
    if isinstance(modes, str):
        modes = (modes,)
    modes = tuple(modes)
    bad = [m for m in modes if m not in MODES]
    if bad or not modes or len(set(modes)) != len(modes):
        raise ValueError(f"modes must be a non-empty list of distinct names of {list(MODES)}, got {list(modes)}")
    return modes


def _check_call(out, cfg, batch, what):
    want = (batch, cfg.chunk_len, cfg.action_dim)
    if out.shape != want or not bool(jnp.all(jnp.isfinite(out))):
        raise RuntimeError(f"{what} returned {out.shape} (finite: {bool(jnp.all(jnp.isfinite(out)))}); "
                           f"expected finite {want}")


def _time_calls(call, iters, warmup):
    """(first output, compile_s, per-call wall times in ms (iters,)) of ``call()``: 1 untimed compiling
    call, ``warmup`` untimed calls, ``iters`` timed calls, each host-synchronised."""
    t0 = time.perf_counter()
    out = _block(call())
    compile_s = time.perf_counter() - t0
    for _ in range(warmup):
        _block(call())
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        _block(call())
        ts.append(time.perf_counter() - t0)
    return out, compile_s, np.asarray(ts) * 1e3


def measure(model: EventVLAPolicy, use_events: bool, *, batch: int = 1, iters: int = 50, warmup: int = 5,
            seed: int = 0, modes: Sequence[str] = MODES, scan_repeats: int = 5, kernels: bool = True) -> dict:
    """Time the policy call of ``model`` in each of ``modes`` (see the module docstring).

    Returns ``{"iters", "batch", "use_events", "modes"}`` plus, per mode (ms per call):
    host: ``median_ms``, ``p90_ms``, ``min_ms``, ``compile_s`` (host-synchronised wall clock,
    ``iters`` calls after ``warmup`` + 1 compiling call); fast: ``fast_median_ms``, ``fast_p90_ms``,
    ``fast_min_ms``, ``fast_compile_s``; scan: ``scan_ms`` (median over ``scan_repeats`` scans of
    ``iters`` chained calls of the wall time / ``iters``), ``scan_min_ms``, ``scan_repeats``,
    ``scan_compile_s``, ``scan_body_kernels``; ``leaves`` (parameter arrays per dispatched call) with
    ``fast`` or ``kernels``; with ``kernels``: ``kernels`` (ENTRY kernels of the
    compiled call), ``kernels_fusion``, ``kernels_custom_call``, ``kernels_other``."""
    for name, v, lo in (("iters", iters, 1), ("warmup", warmup, 0), ("scan_repeats", scan_repeats, 1),
                        ("batch", batch, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    if not isinstance(model, EventVLAPolicy):
        raise ValueError(f"model must be an EventVLAPolicy, got {type(model).__name__}")
    modes = check_modes(modes)
    use_events = bool(use_events)
    cfg = model.cfg
    b = rollout_batch(cfg, batch, use_events, seed)
    res = {"iters": iters, "batch": batch, "use_events": use_events, "modes": list(modes)}
    fast = inference.make_policy_fn(model, use_events) if ("fast" in modes or kernels) else None
    if "host" in modes:
        graphdef, params = nnx.split(model)
        act = policy_call(graphdef, use_events)
        out, c, ms = _time_calls(lambda: act(params, b), iters, warmup)
        _check_call(out, cfg, batch, "policy call")
        res.update(median_ms=float(np.median(ms)), p90_ms=float(np.percentile(ms, 90)), min_ms=float(ms.min()),
                   compile_s=c)
    if "fast" in modes:
        out, c, ms = _time_calls(lambda: fast(b), iters, warmup)
        _check_call(out, cfg, batch, "fast policy call")
        res.update(fast_median_ms=float(np.median(ms)), fast_p90_ms=float(np.percentile(ms, 90)),
                   fast_min_ms=float(ms.min()), fast_compile_s=c)
    if "scan" in modes:
        chained = inference.make_chained_fn(model, use_events, iters)
        (acts, _, calls), c, ms = _time_calls(lambda: chained(b, 0.0), scan_repeats, 1)
        _check_call(acts, cfg, batch, "chained policy call")
        if int(calls) != iters:
            raise RuntimeError(f"the scan ran {int(calls)} policy calls, expected {iters}")
        per = ms / iters
        res.update(scan_ms=float(np.median(per)), scan_min_ms=float(per.min()), scan_repeats=scan_repeats,
                   scan_compile_s=c)
        if kernels:
            text = chained.lower(b).compile().as_text()
            body = inference.while_bodies(text)
            if len(body) == 1:
                res["scan_body_kernels"] = inference.kernel_counts(text, body[0])["total"]
    if fast is not None:
        res["leaves"] = len(fast.leaves)  # parameter arrays passed per dispatched call
    if kernels:
        k = inference.kernel_counts(fast.lower(b).compile().as_text())
        res.update(kernels=k["total"], kernels_fusion=k["fusion"], kernels_custom_call=k["custom_call"],
                   kernels_other=k["other"])
    return res


def measure_interleaved(entries: Sequence[tuple], *, batch: int = 1, iters: int = 50, warmup: int = 5,
                        seed: int = 0) -> list[dict]:
    """Time the rollout's policy call of several models side by side, interleaved.

    entries: ``[(model, use_events), ...]``.  Every call is compiled and warmed up first; then ``iters``
    rounds each time one host-synchronised call of every entry, the order rotating from round to round,
    so load on shared cores hits every entry alike.  Returns one dict per entry: ``median_ms``,
    ``p25_ms``, ``p75_ms``, ``p90_ms``, ``min_ms`` (over the rounds), ``compile_s``, ``iters``,
    ``batch``, ``use_events``, ``kernels`` (ENTRY kernels of the compiled call: the work it dispatches),
    ``rounds_order`` ("rotating")."""
    for name, v, lo in (("iters", iters, 1), ("warmup", warmup, 0), ("batch", batch, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    if not entries:
        raise ValueError("entries must name at least one (model, use_events)")
    calls = []
    for model, use_events in entries:
        if not isinstance(model, EventVLAPolicy):
            raise ValueError(f"model must be an EventVLAPolicy, got {type(model).__name__}")
        use_events = bool(use_events)
        b = rollout_batch(model.cfg, batch, use_events, seed)
        graphdef, params = nnx.split(model)
        act = policy_call(graphdef, use_events)
        t0 = time.perf_counter()
        out = _block(act(params, b))
        compile_s = time.perf_counter() - t0
        _check_call(out, model.cfg, batch, "policy call")
        for _ in range(warmup):
            _block(act(params, b))
        kernels = inference.kernel_counts(act.lower(params, b).compile().as_text())["total"]
        calls.append((act, params, b, compile_s, kernels, use_events))
    n = len(calls)
    times = np.zeros((n, iters))
    for r in range(iters):
        for j in range(n):
            i = (r + j) % n
            act, params, b = calls[i][:3]
            t0 = time.perf_counter()
            _block(act(params, b))
            times[i, r] = (time.perf_counter() - t0) * 1e3
    out = []
    for i, (_, _, _, compile_s, kernels, use_events) in enumerate(calls):
        t = times[i]
        out.append({"median_ms": float(np.median(t)), "p25_ms": float(np.percentile(t, 25)),
                    "p75_ms": float(np.percentile(t, 75)), "p90_ms": float(np.percentile(t, 90)),
                    "min_ms": float(t.min()), "compile_s": compile_s, "iters": iters, "batch": batch,
                    "use_events": use_events, "kernels": int(kernels), "rounds_order": "rotating"})
    return out


def work_order_notes(rows: Sequence[dict]) -> list[str]:
    """Sentences for every pair of rows where one dispatches more kernels yet times faster by more than the
    two rows' interquartile spread: such a figure is noise or a platform effect, not less work."""
    notes = []
    for a in rows:
        for b in rows:
            if a is b or "kernels" not in a or "kernels" not in b:
                continue
            if a["kernels"] > b["kernels"] and a["median_ms"] < b["median_ms"]:
                spread = max(a.get("p75_ms", a["median_ms"]) - a.get("p25_ms", a["median_ms"]),
                             b.get("p75_ms", b["median_ms"]) - b.get("p25_ms", b["median_ms"]))
                beyond = b["median_ms"] - a["median_ms"] > spread
                notes.append(f"{a['label']} dispatches more kernels than {b['label']} ({a['kernels']} vs "
                             f"{b['kernels']}) but timed {'faster' if beyond else 'no slower'} "
                             f"({a['median_ms']:.3f} vs {b['median_ms']:.3f} ms"
                             + (", beyond the interquartile spread" if beyond else ", within the spread")
                             + "): the difference is timing noise or the backend, not less work.")
    return notes


def add_deltas(rows: list[dict], baseline: Optional[str]) -> list[dict]:
    """Set ``dlat_ms`` / ``dlat_pct`` (host), ``fast_dlat_*`` and ``scan_dlat_*`` of every row against
    the row named ``baseline``, for every column both rows have (None if the baseline is absent)."""
    base = next((r for r in rows if r["name"] == baseline), None)
    for r in rows:
        for key, (d_ms, d_pct) in _DELTA.items():
            if key not in r:
                continue
            if base is None or key not in base:
                r[d_ms] = r[d_pct] = None
            else:
                r[d_ms] = r[key] - base[key]
                r[d_pct] = 100.0 * (r[key] / base[key] - 1.0)
    return rows


def markdown(rows: Sequence[dict], baseline_label: str = "RGB only") -> str:
    """The latency rows as a Markdown table: per column present in the rows (host / fast / in-scan)
    the median ms and ΔLat against ``baseline_label`` (ms and %), plus p90 of host and kernels."""
    def has(k):
        return bool(rows) and all(k in r for r in rows)

    def delta(r, d_ms, d_pct):
        if r.get(d_ms) is None:
            return "—"
        return f"{r[d_ms]:+.3f} ({r[d_pct]:+.1f} %)"

    head, cells = ["variant"], [[r["label"]] for r in rows]
    for mode in MODES:
        key, title = MODE_KEYS[mode]
        if not has(key):
            continue
        d_ms, d_pct = _DELTA[key]
        head += [title] + (["p90 (ms)"] if mode == "host" and has("p90_ms") else []) + [f"ΔLat vs {baseline_label}"]
        for c, r in zip(cells, rows):
            c += [f"{r[key]:.3f}"] + ([f"{r['p90_ms']:.3f}"] if mode == "host" and has("p90_ms") else [])
            c.append(delta(r, d_ms, d_pct))
    if has("kernels_fusion"):
        head.append("kernels (fusion / custom-call / other)")
        for c, r in zip(cells, rows):
            c.append(f"{r['kernels']} ({r['kernels_fusion']} / {r['kernels_custom_call']} / {r['kernels_other']})")
    elif has("kernels"):
        head.append("kernels")
        for c, r in zip(cells, rows):
            c.append(str(r["kernels"]))
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(c) + " |" for c in cells]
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


LORA_MODES = ("adapters", "merged")


def run(config: str, variants: Sequence[str], *, batch: int = 1, iters: int = 50, warmup: int = 5,
        dtype: Optional[str] = None, modes: Sequence[str] = MODES, scan_repeats: int = 5,
        lora: Sequence[str] = ("adapters",), progress=sys.stderr) -> dict:
    """Time every variant of experiment config ``config`` in ``modes``; returns the JSON document
    (see ``--json``).  ``lora``: ``adapters`` times the model as trained (LoRA branches computed
    every call), ``merged`` the copy of :func:`eventvla_jax.model.merge_lora` (adapters folded into
    the kernels, as deployed); both give two groups of rows, each with its ΔLat against its own
    RGB-only row."""
    exp = configs.get(config)  # unknown -> ValueError listing the names
    base = exp.policy if dtype is None else exp.policy.replace(dtype=dtype)  # bad dtype -> ValueError
    variants = list(variants)
    if not variants or len(set(variants)) != len(variants):
        raise ValueError(f"variants must be a non-empty list of distinct names, got {variants}")
    built = [(v,) + variant_config(base, v) for v in variants]  # every name checked before any timing
    for name, v, lo in (("batch", batch, 1), ("iters", iters, 1), ("warmup", warmup, 0),
                        ("scan-repeats", scan_repeats, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"--{name} must be an int >= {lo}, got {v!r}")
    modes = check_modes(modes)
    lora = list(lora)
    if not lora or len(set(lora)) != len(lora) or any(m not in LORA_MODES for m in lora):
        raise ValueError(f"lora must be distinct names from {list(LORA_MODES)}, got {lora}")
    rows = []
    for lm in lora:
        group = []
        for name, cfg, use_events, label in built:
            model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
            if lm == "merged":
                model = merge_lora(model)
            r = measure(model, use_events, batch=batch, iters=iters, warmup=warmup, modes=modes,
                        scan_repeats=scan_repeats)
            tag = "" if lora == ["adapters"] else (" (LoRA merged)" if lm == "merged" else " (LoRA adapters)")
            group.append({"name": name, "label": label + tag, "lora": lm, "fusion": cfg.fusion,
                          "queries": cfg.queries, **r})
            if progress is not None:
                cols = ", ".join(f"{m} {r[MODE_KEYS[m][0]]:.3f} ms" for m in modes)
                print(f"[bench_latency] {name} ({lm}): {cols}, {r['kernels']} kernels, {r['leaves']} parameter leaves",
                      file=progress, flush=True)
        rows += add_deltas(group, BASELINE)
    dev = jax.devices()[0]
    return {"config": config, "device": dev.device_kind, "platform": dev.platform, "jax": jax.__version__,
            "dtype": base.dtype, "batch": batch, "iters": iters, "warmup": warmup, "modes": list(modes),
            "scan_repeats": scan_repeats, "lora": lora, "rows": rows}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="small", help=f"experiment config, one of {list(configs.names())}")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--dtype", default=None, help="compute dtype (default: the config's)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help=f"subset of {list(VARIANTS)}")
    ap.add_argument("--modes", nargs="+", default=list(MODES),
                    help=f"columns, a subset of {list(MODES)}: host = nnx.State argument, fast = "
                         "make_policy_fn (flat leaves), scan = per call inside one lax.scan")
    ap.add_argument("--scan-repeats", type=int, default=5, help="timed scans of --iters calls (scan column)")
    ap.add_argument("--lora", nargs="+", default=["adapters"],
                    help=f"subset of {list(LORA_MODES)}: the LoRA branches computed every call (as trained) "
                         "and/or folded into the kernels (model.merge_lora, as deployed); each its own ΔLat")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    a = ap.parse_args(argv)
    doc = run(a.config, a.variants, batch=a.batch, iters=a.iters, warmup=a.warmup, dtype=a.dtype, modes=a.modes,
              scan_repeats=a.scan_repeats, lora=a.lora)
    print(f"\n## Policy-call latency (Table 3 ΔLat) — config {a.config}, {doc['device']} ({doc['platform']}), "
          f"jax {doc['jax']}, {doc['dtype']}, batch {a.batch}; host / fast: median of {a.iters} calls, "
          f"in-scan: median of {a.scan_repeats} scans of {a.iters} chained calls\n")
    print(markdown(doc["rows"]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)
    return doc


if __name__ == "__main__":
    main()
