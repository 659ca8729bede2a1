"""Speed of the learned RGB-to-event simulator against the DVS emulator + PREI path.

Both produce one event map per control step for a batch of environments at the same
resolution, in one run on one device, through the same :class:`EventSource` interface
the environment uses (``make_event_source``):

* ``dvs_prei @ F frames``: the DVS emulator + fused PREI (``dvs_prei``) on the F camera
  frames of a 50 ms control step (F = 5: the env's 100 Hz event camera; F = 25: the
  500 Hz rate of the pseudo-event targets);
* ``learned_prei`` / ``learned_ts``: the frozen U-Net on the causal buffer of the last
  ``history`` control-rate frames (only the current frame is new).

Rendering is excluded from both (the emulator needs F rendered frames per step, the
simulator one; this favours the emulator).  Reported: event maps per second
(= environment control steps per second x batch), median of ``--repeats`` timed calls
after one warm-up call.  The simulator's weights are random unless ``--run-dir`` names a
trained run (speed does not depend on the weights).

    python experiments/bench_rgb2event.py --config small            # 128x128 (GPU figure)
    python experiments/bench_rgb2event.py --config tiny --batch 2   # CPU smoke run
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import configs
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.rgb2event import load_simulator, make_event_source, new_simulator
from eventvla_jax.synthetic import render_video


def _timeit(fn, repeats):
    jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench(cfg, batch: int, repeats: int, frames_list=(5, 25), model=None) -> list[dict]:
    h, w = cfg.data.height, cfg.data.width
    model = new_simulator(cfg) if model is None else model
    rows = []
    step_us = int(round(1e6 / cfg.data.control_hz))
    for f in frames_list:
        src = make_event_source("dvs_prei", dvs_cfg=cfg.data.dvs, prei_cfg=cfg.data.prei)
        ts_s = np.arange(f + 1) * (step_us / f) * 1e-6
        video = render_video(ts_s, h, w)
        ts_us = jnp.asarray(np.round(ts_s[1:] * 1e6).astype(np.int32))
        keys = jax.random.split(jax.random.key(0), batch)
        carry = jax.vmap(lambda k: src.init(k, video[0], 0))(keys)
        frames = jnp.broadcast_to(video[1:], (batch,) + video[1:].shape)
        step = jax.jit(jax.vmap(lambda c, fr: src.step(c, fr, ts_us)[0]))
        dt = _timeit(lambda: step(carry, frames), repeats)
        rows.append({"path": f"dvs_prei @ {f} frames/step", "s_per_call": dt, "maps_per_s": batch / dt})
    video = render_video(np.zeros(1), h, w)
    for kind in ("learned_prei", "learned_ts"):
        src = make_event_source(kind, model=model)
        carry = jax.vmap(lambda k: src.init(k, video[0], 0))(jax.random.split(jax.random.key(0), batch))
        frames = jnp.broadcast_to(video, (batch,) + video.shape)
        step = jax.jit(jax.vmap(lambda c, fr: src.step(c, fr, None)[0]))
        dt = _timeit(lambda: step(carry, frames), repeats)
        rows.append({"path": kind, "s_per_call": dt, "maps_per_s": batch / dt})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="small", help=f"simulator config (resolution, U-Net): {list(configs.names('rgb2event'))}")
    ap.add_argument("--run-dir", default=None, help="optional trained run to load the weights from")
    ap.add_argument("--batch", type=int, default=16, help="environments per call")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--frames", type=int, nargs="+", default=[5, 25],
                    help="DVS frames per 50 ms control step for the emulator rows (5 = 100 Hz, 25 = 500 Hz)")
    ap.add_argument("--json", default=None)
    add_set_argument(ap, help="override a field of the simulator config: data.FIELD / model.FIELD / train.FIELD = VALUE; repeatable")
    a = ap.parse_args(argv)
    try:
        cfg = apply_sets(configs.get(a.config, "rgb2event"), a.sets)
    except ValueError as e:
        ap.error(str(e))
    model = load_simulator(a.run_dir, cfg)[0] if a.run_dir else None
    if a.batch < 1 or a.repeats < 1 or any(f < 1 for f in a.frames):
        ap.error("--batch, --repeats and --frames must be positive")
    rows = bench(cfg, a.batch, a.repeats, frames_list=tuple(a.frames), model=model)
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind}; {cfg.data.height}x{cfg.data.width}, batch {a.batch}, "
          f"U-Net features {cfg.model.features} levels {cfg.model.levels}, history {cfg.model.history}")
    print("| path | ms / call | event maps / s |\n|---|---|---|")
    for r in rows:
        print(f"| {r['path']} | {1e3 * r['s_per_call']:.3f} | {r['maps_per_s']:.1f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"device": dev.device_kind, "config": cfg.name, "batch": a.batch, "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
