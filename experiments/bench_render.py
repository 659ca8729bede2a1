"""Ray caster speed: images/s of ``render`` vmapped over N environments, dense vs tiled side by side.

For each suite scene, image size and camera, both casting methods render the same batch of N
random states (a random task's initial objects, a random gripper pose inside its workspace and
random drawer / door / knob positions, put through ``mj_forward`` on the host) in one ``jit``
of ``vmap(render)``; the table gives images/s (best of ``--repeats``), compile time, the largest
pixel difference between the two methods' images, and the ray-geom tests per pixel each method
evaluates: the dense path G (every drawn geom), the tiled path as run under ``vmap`` (every env
runs the passes of the slowest one) and the mean of the per-env counts.

    python experiments/bench_render.py --suite goal --size 128 --envs 64          # CPU
    python experiments/bench_render.py --suite all --size 64 128 --envs 1024      # GPU
    python experiments/bench_render.py --suite long --shadows --cameras wrist --json out.json
    python experiments/bench_render.py --suite goal --methods tiled --set tile=16 --set heavy_frac=0.25

The tiled method's settings (``render.Tiling``) come from ``--tile`` / ``--k-first`` / ``--k-more`` /
``--heavy-frac``; ``--set FIELD=VALUE`` (repeatable) overrides a field of that config after them.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import render, scene, tasks

FIELDS = ("geom_xpos", "geom_xmat", "cam_xpos", "cam_xmat", "qpos")


def sample_states(suite: str, n: int, seed: int = 0):
    """(MjModel, dict of stacked float32 arrays (n, ...) with the ``FIELDS`` render reads)."""
    m, info = tasks.build_suite_scene(suite)
    suite_tasks = tasks.get_suite(suite)
    inits = [jax.jit(t.init_fn(info)) for t in suite_tasks]
    qpos0 = jnp.asarray(m.qpos0, jnp.float32).at[jnp.asarray(info.finger_qpos_adr)].set(scene.FINGER_OPEN)
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    out = {f: [] for f in FIELDS}
    for i in range(n):
        q = np.asarray(inits[i % len(inits)](jax.random.PRNGKey(int(rng.integers(2**31))), qpos0), np.float64)
        q[info.ee_qpos_adr] = rng.uniform(info.ee_low, info.ee_high)
        q[info.finger_qpos_adr] = rng.uniform(0.0, scene.FINGER_OPEN, 2)
        for _, adr, _, (lo, hi) in info.parts.values():
            q[adr] = rng.uniform(lo, hi)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        out["geom_xpos"].append(d.geom_xpos.copy())
        out["geom_xmat"].append(d.geom_xmat.reshape(-1, 3, 3).copy())
        out["cam_xpos"].append(d.cam_xpos.copy())
        out["cam_xmat"].append(d.cam_xmat.reshape(-1, 3, 3).copy())
        out["qpos"].append(d.qpos.copy())
    return m, {f: jnp.asarray(np.stack(v), jnp.float32) for f, v in out.items()}


def tiling_config(args) -> render.Tiling:
    """The tiled method's settings: ``--tile`` / ``--k-first`` / ``--k-more`` / ``--heavy-frac``, then the ``--set``
    items (ValueError for a bad value or an unknown field, listing the valid ones)."""
    return apply_sets(render.Tiling(args.tile, args.k_first, args.k_more, args.heavy_frac), args.sets)


def batched(rm, camera, size, shadows, method, tiling):
    def one(dd):
        return render.render(rm, SimpleNamespace(**dd), camera, size, size, shadows, method=method, tiling=tiling)

    return jax.jit(jax.vmap(one))


def timed(fn, x, repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(x))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        best = min(best, time.perf_counter() - t0)
    return out, compile_s, best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", nargs="+", default=["goal"], help="suite names, or 'all'")
    ap.add_argument("--size", type=int, nargs="+", default=[128], help="square image sizes (pixels)")
    ap.add_argument("--envs", type=int, default=64, help="environments per vmapped batch")
    ap.add_argument("--cameras", nargs="+", default=["agentview", "wrist"])
    ap.add_argument("--shadows", action="store_true", help="also cast the shadow rays")
    ap.add_argument("--methods", nargs="+", default=["dense", "tiled"], choices=render.METHODS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tile", type=int, default=render.Tiling.tile)
    ap.add_argument("--k-first", type=int, default=render.Tiling.k_first)
    ap.add_argument("--k-more", type=int, default=render.Tiling.k_more)
    ap.add_argument("--heavy-frac", type=float, default=render.Tiling.heavy_frac)
    ap.add_argument("--json", type=Path, default=None)
    add_set_argument(ap, help="override a field of the tiling config (render.Tiling) after its flags: FIELD=VALUE, "
                              "VALUE read as JSON or else a string; repeatable")
    a = ap.parse_args(argv)
    suites = list(tasks.SUITE_NAMES) if a.suite == ["all"] else a.suite
    for s in suites:
        if s not in tasks.SUITE_NAMES:
            ap.error(f"unknown suite {s!r}; choose from {tasks.SUITE_NAMES} or 'all'")
    if a.envs < 1 or a.repeats < 1:
        ap.error("--envs and --repeats must be >= 1")
    tiling = tiling_config(a)  # ValueError for a bad value or --set field, before any scene is built
    rows = []
    for suite in suites:
        m, data = sample_states(suite, a.envs, a.seed)
        rm = render.make_render_model(m)
        n_geom = int(rm.geom.shape[0])
        for size in a.size:
            for cam in a.cameras:
                stats = jax.jit(jax.vmap(lambda dd, cam=cam, size=size: render.tile_stats(
                    rm, SimpleNamespace(**dd), cam, size, size, tiling)))(data)
                per_env = np.asarray(stats["tests"])
                cands = np.asarray(stats["candidates"])
                images = {}
                for method in a.methods:
                    img, c, t = timed(batched(rm, cam, size, a.shadows, method, tiling), data, a.repeats)
                    images[method] = np.asarray(img)
                    tests = float(n_geom) if method == "dense" else float(per_env.max())
                    rows.append({"suite": suite, "geoms": n_geom, "size": size, "camera": cam, "method": method,
                                 "envs": a.envs, "shadows": a.shadows, "images_per_s": a.envs / t,
                                 "compile_s": c, "tests_per_px": tests,
                                 "tests_per_px_mean": float(n_geom) if method == "dense" else float(per_env.mean()),
                                 "cand_per_tile_mean": float(cands.mean()), "cand_per_tile_max": int(cands.max())})
                    print(f"  done {suite} {size} {cam} {method}", file=sys.stderr, flush=True)
                if len(images) == 2:
                    diff = np.abs(images["dense"] - images["tiled"]).max(-1)
                    for r in rows[-2:]:
                        r["max_abs_diff"] = float(diff.max())
                        r["px_differ_pct"] = 100.0 * float(np.mean(diff > 1e-3))
    dev = jax.devices()[0].device_kind
    print(f"\n## Ray caster images/s — {dev}, jax {jax.__version__}, {a.envs} envs per batch, "
          f"shadows {'on' if a.shadows else 'off'}, {tiling}\n")
    print("px differ: pixels whose colour differs by > 1e-3 between the methods (coplanar faces of two "
          "geoms and grazing rays, where float32 rounding picks the surface)\n")
    print("| suite (G) | size | camera | method | images/s | speed-up | tests/px (batched) | tests/px (mean) "
          "| cand/tile mean, max | px differ | compile (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    base = {}
    for r in rows:
        k = (r["suite"], r["size"], r["camera"])
        if r["method"] == "dense":
            base[k] = r["images_per_s"]
        sp = r["images_per_s"] / base[k] if k in base else float("nan")
        print(f"| {r['suite']} ({r['geoms']}) | {r['size']} | {r['camera']} | {r['method']} | "
              f"{r['images_per_s']:,.0f} | {sp:.2f}x | {r['tests_per_px']:.1f} | {r['tests_per_px_mean']:.1f} | "
              f"{r['cand_per_tile_mean']:.1f}, {r['cand_per_tile_max']} | {r.get('px_differ_pct', float('nan')):.2f}% | "
              f"{r['compile_s']:.1f} |")
    if a.json:
        a.json.write_text(json.dumps({"device": dev, "jax": jax.__version__, "tiling": vars(a), "rows": rows},
                                     indent=1, default=str))


if __name__ == "__main__":
    main()
