"""What JAX's persistent compilation cache saves (``eventvla_jax.pipeline.compile_cache``, on by default in
run_all and eval_cross): the evaluation rollouts of one sweep compiled three ways, each in a fresh process.

* ``off``   -- no cache (every process compiles everything; what every run paid before the default);
* ``cold``  -- an empty cache folder (compiles, then writes the executables: the cost of filling it);
* ``warm``  -- the same folder again (the executables are read back: a rerun, a resumed run, the next call
  of a device campaign).

Each row is one ``experiments/bench_sweep.py`` process with ``--json`` (its compile time, measured by
``eval.sweep.precompile`` and split into tracing, lowering and XLA, whether the executable came from the
cache, its run time and the process's wall time), so the rows differ only in the cache;
the success counts must agree (a cached executable changes no result: checked).  Prints a table.

    python experiments/bench_compile_cache.py                                  # CPU: object suite, tiny policy
    python experiments/bench_compile_cache.py --config small --suites spatial object --trials 5   # GPU
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from eventvla_jax.pipeline.jsonio import write_json_atomic

HERE = os.path.dirname(os.path.abspath(__file__))
MODES = ("off", "cold", "warm")


def _folder_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs) if os.path.isdir(path) else 0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny", help="experiment preset of the policy (bench_sweep --config)")
    ap.add_argument("--suites", nargs="+", default=["object"])
    ap.add_argument("--levels", nargs="+", default=["clean", "ll_severe"])
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--batch", type=int, default=None, help="envs per call (bench_sweep --batch)")
    ap.add_argument("--max-steps", type=int, default=12, help="control steps per episode (compile does not depend "
                                                               "on it much; keeps the run part short)")
    ap.add_argument("--json", default=None, help="write the rows here")
    a = ap.parse_args(argv)
    if a.trials < 1 or (a.batch is not None and a.batch < 1) or a.max_steps < 1:
        raise SystemExit("--trials, --batch and --max-steps must be >= 1")
    work = tempfile.mkdtemp(prefix="bench_compile_cache_")
    cache = os.path.join(work, "cache")
    base = [sys.executable, os.path.join(HERE, "bench_sweep.py"), "--config", a.config, "--suites", *a.suites,
            "--levels", *a.levels, "--trials", str(a.trials), "--max-steps", str(a.max_steps), "--no-split"]
    if a.batch:
        base += ["--batch", str(a.batch)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")
           and k not in ("JAX_ENABLE_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
    rows = []
    try:
        for mode in MODES:
            out = os.path.join(work, f"{mode}.json")
            cmd = base + ["--json", out] + ([] if mode == "off" else ["--compile-cache", cache])
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise SystemExit(f"bench_sweep failed ({mode}):\n{proc.stderr[-3000:]}")
            doc = json.load(open(out))
            r = doc["rows"]
            rows.append({"mode": mode, "compile_s": sum(x["compile_s"] for x in r), "run_s": sum(x["run_s"] for x in r),
                         **{k: sum(x.get(k, 0.0) for x in r) for k in ("trace_s", "lower_s", "xla_s")},
                         "cache_hits": [x.get("cache_hit") for x in r if "cache_hit" in x],
                         "process_wall_s": wall, "successes": [x["successes"] for x in r],
                         "cache_bytes": _folder_bytes(cache), "device": doc["settings"]["device"]})
            print(f"  {mode}: compile {rows[-1]['compile_s']:.1f} s, process {wall:.1f} s", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if len({json.dumps(r["successes"]) for r in rows}) != 1:
        raise SystemExit(f"the cache changed a result: {[(r['mode'], r['successes']) for r in rows]}")
    off = rows[0]
    print(f"\n## Persistent compilation cache -- {off['device']}, policy {a.config}, suites {' '.join(a.suites)}, "
          f"{len(a.levels)} levels, {a.max_steps} steps\n")
    print("| cache | rollout compile (s) | trace / lower / XLA (s) | from the cache | vs off | process wall (s) | vs off "
          "| cache folder (MiB) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        hits = f"{sum(bool(h) for h in r['cache_hits'])} of {len(r['cache_hits'])}"
        print(f"| {r['mode']} | {r['compile_s']:.1f} | {r['trace_s']:.1f} / {r['lower_s']:.1f} / {r['xla_s']:.1f} | "
              f"{hits} | {r['compile_s'] / off['compile_s']:.2f}x | "
              f"{r['process_wall_s']:.1f} | {r['process_wall_s'] / off['process_wall_s']:.2f}x | "
              f"{r['cache_bytes'] / 2 ** 20:.1f} |")
    res = {"settings": vars(a), "rows": rows}
    if a.json:
        write_json_atomic(a.json, res)
    return res


if __name__ == "__main__":
    main()
