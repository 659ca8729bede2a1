"""Latency of the policy call of the closed-loop rollout, three ways (Table 3's ΔLat column).

The measurement behind ``experiments/bench_latency.py`` (one row per interface variant) and
``experiments/run_all.py``'s latency stage (the trained checkpoints, :func:`measure_interleaved`); ``--iters``, ``--warmup``, ``--modes`` and
``--scan-repeats`` below are that script's switches and the keyword arguments of :func:`measure`.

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
"""
from __future__ import annotations

import time
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..model import EventVLAPolicy, PolicyConfig, synthetic_batch
from . import inference
from .rollout import policy_actions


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

