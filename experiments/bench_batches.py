"""Where a training batch comes from: the host loader against the device-resident gather, one table.

Writes a synthetic demo dataset of the given size (random uint8 images and event maps, the shard format of
``make_demos``) to a temporary folder and times, per batch of ``--batch`` anchors, side by side:

* ``host get``: :meth:`DemoDataset.get` (NumPy gather + decode to float32 on the host);
* ``host get + device_put``: the same, copied to the device (what the train loop's prefetch threads do);
* ``device gather``: :meth:`DeviceBatches.get` (one jitted gather + decode from the device-resident rows);
* ``device copy (ceiling)``: a plain on-device copy of the batch's float32 bytes, the bound any gather
  that writes the batch is held to;

each for a stage-1 batch (no events) and a stage-3 batch (event history and future-PREI target).  The
``MB`` column is the batch's float32 bytes, ``GB/s`` those bytes over the time.  With the device's peak
bandwidth known (H100 / H200) it also says how close the gather comes to it.

    python experiments/bench_batches.py                                  # 64 px, wrist view, batch 64
    python experiments/bench_batches.py --size 32 --episodes 20 --steps 120 --repeats 10 --json out.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from eventvla_jax.data import DemoDataset, ShardWriter
from eventvla_jax.data.device_batches import DeviceBatches
from eventvla_jax.hardware import hbm_peak

def write_dataset(root, *, size: int, episodes: int, steps: int, wrist: bool, seed: int = 0) -> None:
    """``episodes`` random episodes of ``steps`` steps in one shard (uint8 event maps, ~10 % active)."""
    rng = np.random.default_rng(seed)
    w = ShardWriter(root, "object", "bench_task", "pick up the bench object and place it in the basket",
                    image_size=size)
    for e in range(episodes):
        prei = rng.random((steps, size, size, 3), dtype=np.float32)
        prei[prei < 0.9] = 0.0
        ep = {"agentview": rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8), "prei": prei,
              "proprio": rng.standard_normal((steps, 8)).astype(np.float32),
              "action": rng.uniform(-1, 1, (steps, 7)).astype(np.float32)}
        if wrist:
            ep["wrist"] = rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8)
        w.add_episode(ep, seed=e)
    w.close()


def median_ms(fn, repeats: int) -> float:
    jax.block_until_ready(fn(0))  # warm-up (and compile)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(i + 1))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def batch_bytes(b) -> int:
    return sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=64, help="image size (px)")
    ap.add_argument("--episodes", type=int, default=110)
    ap.add_argument("--steps", type=int, default=120, help="steps per episode")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--history", type=int, default=8)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--no-wrist", action="store_true")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json", help="also write the rows here")
    a = ap.parse_args(argv)
    for name in ("size", "episodes", "steps", "batch", "history", "chunk", "repeats"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(a, name)}")
    dev = jax.devices()[0]
    _, peak = hbm_peak()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(tmp, size=a.size, episodes=a.episodes, steps=a.steps, wrist=not a.no_wrist)
        ds = DemoDataset(tmp, history=a.history, chunk=a.chunk, use_wrist=not a.no_wrist)
        t0 = time.perf_counter()
        dbs = DeviceBatches(ds)
        jax.block_until_ready(dbs.get([0]))  # the upload is asynchronous: wait for it
        upload_s = time.perf_counter() - t0

        def idx(i):
            return ds.sample_indices(0, i, a.batch)

        for stage, ev in (("stage 1 (no events)", False), ("stage 3 (events)", True)):
            mb = batch_bytes(ds.get(idx(0), with_events=ev))
            flat = jnp.zeros(mb // 4, jnp.float32)
            copy = jax.jit(lambda x, i: x + i.astype(jnp.float32))  # reads and writes the batch's bytes once
            variants = {
                "host get": lambda i: ds.get(idx(i), with_events=ev),
                "host get + device_put": lambda i: jax.device_put(ds.get(idx(i), with_events=ev)),
                "device gather": lambda i: dbs.get(idx(i), with_events=ev),
                "device copy (ceiling)": lambda i: copy(flat, jnp.int32(i)),
            }
            for name, fn in variants.items():
                ms = median_ms(fn, a.repeats)
                rows.append({"stage": stage, "source": name, "ms": ms, "mb": mb / 1e6, "gb_s": mb / ms / 1e6})
            same = jax.tree_util.tree_map(lambda d, h: bool(np.array_equal(np.asarray(d), h)),
                                          dbs.get(idx(3), with_events=ev), ds.get(idx(3), with_events=ev))
            if not all(jax.tree_util.tree_leaves(same)):  # the device gather must be the host loader, bit for bit
                raise SystemExit(f"device gather differs from the host loader ({stage}): {same}")
    print(f"# Batch sources: {dev.device_kind} ({dev.platform}), jax {jax.__version__}; {a.episodes} episodes x "
          f"{a.steps} steps at {a.size} px{'' if a.no_wrist else ' + wrist'}, batch {a.batch}, history {a.history}, "
          f"chunk {a.chunk}; device-resident rows {dbs.nbytes / 1e6:.0f} MB uploaded in {upload_s:.2f} s; "
          f"median of {a.repeats}\n")
    print("| batch | source | ms / batch | MB / batch (float32) | GB/s |" + (" % of peak |" if peak else ""))
    print("|---|---|---|---|---|" + ("---|" if peak else ""))
    for r in rows:
        pct = f" {100 * r['gb_s'] * 1e9 / peak:.1f} |" if peak else ""
        print(f"| {r['stage']} | {r['source']} | {r['ms']:.3f} | {r['mb']:.1f} | {r['gb_s']:.1f} |{pct}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"device": dev.device_kind, "platform": dev.platform, "args": vars(a), "rows": rows,
                       "device_rows_mb": dbs.nbytes / 1e6, "upload_s": upload_s}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
