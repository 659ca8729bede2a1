"""Table 3's ΔLat column: latency of the policy call per interface variant, three ways.

    python experiments/bench_latency.py --config small [--batch 1] [--iters 50] [--warmup 5]
        [--dtype bfloat16] [--variants none routed ...] [--modes host fast scan] [--scan-repeats 5]
        [--json out.json]
    python experiments/bench_latency.py --config tiny --iters 5        # CPU smoke run

Times the policy call of the closed-loop rollout in up to three columns (``--modes``: ``host``,
``fast``, ``scan``) with :func:`eventvla_jax.eval.latency.measure`; that module's docstring describes
what each column times and how ``kernels`` are counted.  ΔLat = median - median of the RGB-only
row (``none``), in ms and %, for every column.

One row per variant (the experiment's policy with ``fusion`` / ``queries`` replaced;
``routed_no_events`` is the routed model with ``use_events=False``, "Ours w/o event").
Parameters are freshly initialised (latency does not depend on their values); ``run_all.py``
times the trained checkpoints with :func:`eventvla_jax.eval.latency.measure_interleaved`.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Optional, Sequence

import jax
from flax import nnx

import configs
from eventvla_jax.eval.latency import MODE_KEYS, MODES, add_deltas, check_modes, markdown, measure
from eventvla_jax.model import EventVLAPolicy, PolicyConfig, merge_lora
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides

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
        lora: Sequence[str] = ("adapters",), sets: Sequence[str] = (), progress=sys.stderr) -> dict:
    """Time every variant of experiment config ``config`` in ``modes``; returns the JSON document
    (see ``--json``).  ``lora``: ``adapters`` times the model as trained (LoRA branches computed
    every call), ``merged`` the copy of :func:`eventvla_jax.model.merge_lora` (adapters folded into
    the kernels, as deployed); both give two groups of rows, each with its ΔLat against its own
    RGB-only row.  ``sets``: ``--set`` items on the experiment (``policy.FIELD=VALUE``, ...)."""
    exp = apply_experiment_overrides(configs.get(config), sets)  # unknown name / field -> ValueError listing them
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
    add_set_argument(ap, help="override a field of the experiment's policy before the variants: policy.FIELD=VALUE (JSON or a string); repeatable")
    a = ap.parse_args(argv)
    doc = run(a.config, a.variants, batch=a.batch, iters=a.iters, warmup=a.warmup, dtype=a.dtype, modes=a.modes,
              scan_repeats=a.scan_repeats, lora=a.lora, sets=a.sets)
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
