"""Throughput of the event representations and of the DVS emulator.

Prints two Markdown tables:

1. PREI and time surface in events/s for 1e5 / 1e6 / 1e7 events at 128x128,
   346x260 (DAVIS346) and 640x480, side by side in one run: our jitted ``jnp``
   path, a vectorised float64 NumPy implementation (``np.bincount``), Tonic's
   ``ToTimesurface`` / ``ToFrame`` on the same events (when Tonic is
   installed), and a bare ``jnp`` scatter-add of the same events (the ceiling
   any PREI kernel is held to).  On a GPU it also prints the achieved bytes/s
   against the card's HBM bandwidth (bytes = the event arrays read once plus
   the output map written once — a lower bound on traffic).
2. The DVS emulator in frames/s (materialised event list vs the fused
   ``dvs_prei`` path) at 128x128 and 346x260.

    python experiments/bench_events.py                    # full table
    python experiments/bench_events.py --quick            # small sizes only
    python experiments/bench_events.py --json out.json    # also save rows
"""
from __future__ import annotations

import argparse
import functools
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eventvla_jax.events import EventStream, PREIConfig, TimeSurfaceConfig, prei, time_surface
from eventvla_jax.events.scenes import list_capacity, moving_scene_frames
from eventvla_jax.hardware import hbm_peak

RESOLUTIONS = {"128x128": (128, 128), "346x260": (260, 346), "640x480": (480, 640)}
EVENT_BYTES = 4 + 4 + 4 + 1 + 1  # x, y, t int32 + p int8 + valid bool


def make_events(n, h, w, seed=0, span_us=40_000):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n, dtype=np.int64))
    return rng.integers(0, w, n), rng.integers(0, h, n), t, rng.choice(np.array([-1, 1]), n)


def timeit(fn, repeats, warmup=1):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


# ----------------------------------------------------------- NumPy baselines
def numpy_prei(x, y, t, h, w, t_end, cfg=PREIConfig()):
    """Vectorised float64 PREI (same maths as the library, np.bincount)."""
    age = (t_end - t).astype(np.float64)
    keep = (age >= 0) & (age < cfg.window_us)
    idx = (y * w + x)[keep]
    age = age[keep]
    a_ins = np.bincount(idx, np.exp(-age / cfg.tau_ins_us), h * w).reshape(h, w)
    a_sal = np.bincount(idx, np.exp(-age / cfg.tau_sal_us), h * w).reshape(h, w)
    c = np.bincount(idx, None, h * w).reshape(h, w).astype(np.float64)
    r = cfg.ksize // 2
    g = np.exp(-0.5 * ((np.arange(cfg.ksize) - r) / cfg.sigma) ** 2)
    g /= g.sum()
    p = np.pad(a_sal, r, mode="reflect")
    p = sum(g[k] * p[k : k + h, :] for k in range(cfg.ksize))
    b = sum(g[k] * p[:, k : k + w] for k in range(cfg.ksize))
    nz = c[c > 0]
    kappa = max(1.0, float(np.percentile(nz, cfg.percentile))) if nz.size else 1.0
    return np.stack([np.tanh(a_ins / cfg.kappa_ins), np.tanh(a_sal / (cfg.eta * b + cfg.eps)), np.tanh(c / kappa)], -1)


def numpy_time_surface(x, y, t, p, h, w, t_end, tau):
    keep = t <= t_end
    idx = ((y * w + x) * 2 + (p > 0))[keep]
    last = np.full(h * w * 2, -np.inf)
    np.maximum.at(last, idx, t[keep].astype(np.float64))
    return np.where(np.isfinite(last), np.exp(-(t_end - last) / tau), 0.0).reshape(h, w, 2)


def tonic_transforms(h, w, t_end, tau):
    try:
        import tonic.transforms as T
    except Exception:  # noqa: BLE001 - tonic is optional (extra "bench")
        return None
    sensor = (w, h, 2)
    ts = T.ToTimesurface(sensor_size=sensor, dt=float(t_end), tau=float(tau))
    fr = T.ToFrame(sensor_size=sensor, n_time_bins=1)
    return ts, fr


def tonic_events(x, y, t, p):
    ev = np.zeros(len(x), dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    ev["x"], ev["y"], ev["t"], ev["p"] = x, y, t, (p > 0)
    return ev


# ------------------------------------------------------------------ tables
def bench_representations(event_counts, resolutions, repeats, with_numpy=True):
    kind, peak = hbm_peak()
    on_gpu = jax.devices()[0].platform == "gpu"
    t_end = 40_000
    tcfg = TimeSurfaceConfig()
    prei_j = jax.jit(functools.partial(prei, local=True))  # t_end in the stream's base (t0_us = 0)
    ts_j = jax.jit(functools.partial(time_surface, local=True))

    @jax.jit
    def scatter_only(s):
        return jnp.zeros(s.height * s.width, jnp.float32).at[s.y * s.width + s.x].add(1.0)

    rows = []
    for res in resolutions:
        h, w = RESOLUTIONS[res]
        for n in event_counts:
            x, y, t, p = make_events(n, h, w)
            s = EventStream.from_numpy(x, y, t, p, h, w, t0_us=0)
            out_bytes = {"prei": h * w * 3 * 4, "ts": h * w * 2 * 4}
            row = {"res": res, "events": n}
            row["scatter"] = n / timeit(lambda: scatter_only(s).block_until_ready(), repeats)
            row["prei_jnp"] = n / timeit(lambda: prei_j(s, t_end).block_until_ready(), repeats)
            row["ts_jnp"] = n / timeit(lambda: ts_j(s, t_end).block_until_ready(), repeats)
            if peak:
                row["prei_gbs"] = (n * EVENT_BYTES + out_bytes["prei"]) * row["prei_jnp"] / n / 1e9
                row["prei_hbm_pct"] = 100 * row["prei_gbs"] * 1e9 / peak
            if with_numpy:
                reps = max(1, min(repeats, 3))
                row["prei_numpy"] = n / timeit(lambda: numpy_prei(x, y, t, h, w, t_end), reps, 0)
                row["ts_numpy"] = n / timeit(lambda: numpy_time_surface(x, y, t, p, h, w, t_end, tcfg.tau_us), reps, 0)
                tt = tonic_transforms(h, w, t_end, tcfg.tau_us)
                if tt is not None and n <= 1_000_000:
                    ev = tonic_events(x, y, t, p)
                    row["ts_tonic"] = n / timeit(lambda: tt[0](ev), 1, 0)
                    row["frame_tonic"] = n / timeit(lambda: tt[1](ev), reps, 0)
            rows.append(row)
            print(f"  done {res} {n:.0e} events", file=sys.stderr, flush=True)
    return rows, kind, peak, on_gpu


def bench_dvs(resolutions, n_frames, repeats, batches=(1, 64)):
    """Frames/s of the emulator on one sweeping-bar video, and on a vmapped
    batch of videos (what a batched env feeds it); frames/s counts every video.
    The event list holds every event (:func:`eventvla_jax.events.scenes.list_capacity`; checked before timing)."""
    from eventvla_jax.events import DVSConfig, dvs, dvs_prei

    rows = []
    for res in resolutions:
        h, w = RESOLUTIONS[res]
        frames, ts = moving_scene_frames(n_frames, h, w)
        f, t = jnp.asarray(frames), jnp.asarray(ts)
        for b in batches:
            if b > 1 and h * w > 128 * 128:
                continue
            keys = jax.random.split(jax.random.PRNGKey(0), b)
            cfg = DVSConfig(capacity=list_capacity(frames, ts, keys))
            fb = jnp.broadcast_to(f, (b,) + f.shape)
            run_list = jax.jit(jax.vmap(lambda f_, k: dvs(f_, t, cfg, key=k)[0].x))
            run_fused = jax.jit(jax.vmap(lambda f_, k: dvs_prei(f_, t, cfg=cfg, key=k)[0]))
            lost = int(jnp.max(jax.jit(jax.vmap(lambda f_, k: dvs(f_, t, cfg, key=k)[2].n_overflow))(fb, keys)))
            if lost:
                raise RuntimeError(f"dvs {res} batch {b}: capacity {cfg.capacity} dropped {lost} events")
            row = {"res": res, "frames": n_frames, "batch": b, "capacity": cfg.capacity}
            row["dvs_list_fps"] = b * n_frames / timeit(lambda: run_list(fb, keys).block_until_ready(), repeats)
            row["dvs_fused_fps"] = b * n_frames / timeit(lambda: run_fused(fb, keys).block_until_ready(), repeats)
            rows.append(row)
            print(f"  done dvs {res} batch {b}", file=sys.stderr, flush=True)
    return rows


def fmt(v, unit=1e6):
    return "—" if v is None else f"{v / unit:,.1f}"


def print_tables(rows, dvs_rows, kind, peak):
    print(f"\n## Representations — device: {kind}, jax {jax.__version__}, {platform.processor() or platform.machine()}\n")
    head = "| res | events | scatter-add only | PREI jnp | PREI NumPy | TS jnp | TS NumPy | TS Tonic | ToFrame Tonic |"
    if peak:
        head += " PREI GB/s | % HBM |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        line = (f"| {r['res']} | {r['events']:.0e} | {fmt(r['scatter'])} | {fmt(r['prei_jnp'])} | {fmt(r.get('prei_numpy'))} | "
                f"{fmt(r['ts_jnp'])} | {fmt(r.get('ts_numpy'))} | {fmt(r.get('ts_tonic'))} | {fmt(r.get('frame_tonic'))} |")
        if peak:
            line += f" {r['prei_gbs']:.1f} | {r['prei_hbm_pct']:.1f} |"
        print(line)
    print("\n(M events/s, median of repeats; '—' = not run)")
    if dvs_rows:
        print("\n## DVS emulator (frames at 1 kHz, one sweeping bar)\n")
        print("| res | frames per video | videos (vmap) | events list (frames/s) | fused dvs_prei (frames/s) |")
        print("|---|---|---|---|---|")
        for r in dvs_rows:
            print(f"| {r['res']} | {r['frames']} | {r['batch']} | {r['dvs_list_fps']:,.0f} | {r['dvs_fused_fps']:,.0f} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1e5 / 1e6 events at 128x128 and 346x260 only")
    ap.add_argument("--events", type=float, nargs="+", default=None)
    ap.add_argument("--res", nargs="+", default=None, choices=sorted(RESOLUTIONS))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-numpy", action="store_true", help="skip the NumPy/Tonic columns")
    ap.add_argument("--dvs-frames", type=int, default=40)
    ap.add_argument("--dvs-batches", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--no-dvs", action="store_true", help="skip the DVS emulator table")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    counts = [int(c) for c in (a.events or ([1e5, 1e6] if a.quick else [1e5, 1e6, 1e7]))]
    res = a.res or (["128x128", "346x260"] if a.quick else list(RESOLUTIONS))
    rows, kind, peak, _ = bench_representations(counts, res, a.repeats, not a.no_numpy)
    dvs_rows = [] if a.no_dvs else bench_dvs([r for r in res if r != "640x480"], a.dvs_frames, a.repeats, a.dvs_batches)
    print_tables(rows, dvs_rows, kind, peak)
    if a.json:
        a.json.write_text(json.dumps({"device": kind, "jax": jax.__version__, "rows": rows, "dvs": dvs_rows}, indent=1))


if __name__ == "__main__":
    main()
