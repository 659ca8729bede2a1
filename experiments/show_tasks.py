"""Look at the task suites: a PNG grid of every task's initial agentview scene, the scripted expert's
per-task success table, and optionally a GIF per suite of the expert solving one task shown as
RGB | LL-Severe (``degrade.apply``) | PREI.

    python experiments/show_tasks.py --grid docs/tasks_grid.png --tile 64
    python experiments/show_tasks.py --suite object --seeds 2            # expert success table
    python experiments/show_tasks.py --suite goal --gif docs/ --tile 64   # events on: slow on a CPU
    python experiments/show_tasks.py --suite object --grid /tmp/g.png --set layout_shift=0.05 --set shadows=true

Rows of the grid are the suites (spatial, object, goal, long), columns the ten tasks in registry order.
The success table runs the expert with rendering at 16 px, no wrist view and no events (the expert is
privileged: it reads the MJX state), all ``seeds x tasks`` episodes in one vmapped batch.
``--set FIELD=VALUE`` (repeatable; ``SECTION.FIELD=VALUE`` for a nested config such as ``dvs``) overrides a
field of all three env configs (``sim.env.EnvConfig``, :func:`env_configs`); ``--set image_size=N``
overrides ``--tile`` and the table's 16 px.
"""
from __future__ import annotations

import argparse
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from eventvla_jax import degrade
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import expert as expert_lib
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import EnvConfig


def env_configs(tile: int, sets=()) -> dict:
    """The env config of each output with the ``--set`` items ``sets`` applied: ``"grid"`` (``tile`` px, no wrist,
    no events), ``"table"`` (the expert table's: 16 px, no wrist, no events) and ``"gif"`` (``tile`` px, no wrist,
    events on).  ValueError for a bad value or an unknown field (listing the valid ones)."""
    grid = EnvConfig(image_size=tile, render_wrist=False, events=False)
    cfgs = {"grid": grid, "table": dataclasses.replace(grid, image_size=16),
            "gif": dataclasses.replace(grid, events=True)}
    return {k: apply_sets(c, sets) for k, c in cfgs.items()}


def initial_scenes(suite: str, tile: int, seed: int = 0, cfg=None) -> np.ndarray:
    """(10, tile, tile, 3) float32 agentview images of the ten tasks' initial states (cfg: the env config,
    default ``env_configs(tile)["grid"]``)."""
    env = tasks_lib.make_suite_env(suite, cfg or env_configs(tile)["grid"])
    keys = jax.random.split(jax.random.PRNGKey(seed), env.num_tasks)
    st = env.reset_batch(keys, np.arange(env.num_tasks))
    return np.asarray(st.obs["rgb"])


def write_grid(path: str, suites, tile: int, pad: int = 2, cfg=None) -> None:
    from PIL import Image

    rows = [initial_scenes(s, tile, cfg=cfg) for s in suites]
    tile = rows[0].shape[1]  # cfg's image size
    n = max(len(r) for r in rows)
    h = len(rows) * (tile + pad) + pad
    w = n * (tile + pad) + pad
    canvas = np.ones((h, w, 3), np.float32)
    for i, r in enumerate(rows):
        for j, img in enumerate(r):
            y, x = pad + i * (tile + pad), pad + j * (tile + pad)
            canvas[y:y + tile, x:x + tile] = img
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    Image.fromarray((np.clip(canvas, 0, 1) * 255 + 0.5).astype(np.uint8)).save(path, optimize=True)
    print(f"wrote {path} ({w}x{h}, {os.path.getsize(path) / 1024:.1f} KiB)")


def write_gif(out_dir: str, suite: str, task: int, tile: int, seed: int = 0, every: int = 2, cfg=None) -> str:
    """GIF of the expert solving ``task`` of ``suite``: RGB | LL-Severe | PREI (latest map) per frame (cfg: the
    env config, default ``env_configs(tile)["gif"]``)."""
    from PIL import Image

    env = tasks_lib.make_suite_env(suite, cfg or env_configs(tile)["gif"])
    ex = expert_lib.make_expert(env, suite)
    steps = tasks_lib.suite_horizon(suite)

    def run(key, t):
        st = env.reset(key, t)
        es = ex.init(st)

        def body(c, _):
            st, es = c
            a, es = ex.action(es, st)
            st = env.step(st, a)
            return (st, es), (st.obs["rgb"], st.obs["prei"][-1], st.done)

        _, out = jax.lax.scan(body, (st, es), None, length=steps)
        return out

    rgb, prei, done = jax.jit(run)(jax.random.PRNGKey(seed), jnp.int32(task))
    n = int(np.argmax(np.asarray(done))) + 1 if np.asarray(done).any() else steps
    rgb, prei = rgb[:n], prei[:n]
    dark = degrade.apply(rgb, "ll_severe", jax.random.PRNGKey(seed + 1))
    frames = np.concatenate([np.asarray(rgb), np.asarray(dark), np.clip(np.asarray(prei), 0, 1)], axis=2)
    ims = [Image.fromarray((f * 255 + 0.5).astype(np.uint8)) for f in frames[::every]]
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"expert_{suite}_{tasks_lib.get_suite(suite)[task].name}.gif")
    ims[0].save(path, save_all=True, append_images=ims[1:], duration=50 * every, loop=0)
    print(f"wrote {path} ({len(ims)} frames)")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="all", help=f"one of {list(tasks_lib.SUITE_NAMES)} or 'all'")
    ap.add_argument("--seeds", type=int, default=0, help="episodes per task for the expert table (0: skip)")
    ap.add_argument("--tasks", default="", help="comma-separated task indices for the table (default all)")
    ap.add_argument("--grid", default="", help="write the initial-scene PNG grid here (e.g. docs/tasks_grid.png)")
    ap.add_argument("--tile", type=int, default=64, help="image size of one grid tile / GIF panel (16..256)")
    ap.add_argument("--gif", default="", help="write one expert GIF per suite into this folder")
    ap.add_argument("--gif-task", type=int, default=0, help="task index shown in the GIFs")
    add_set_argument(ap, help="override a field of the env configs (EnvConfig) after the flags: FIELD=VALUE or "
                              "SECTION.FIELD=VALUE (e.g. layout_shift=0.05, dvs.threshold_on=0.3), VALUE read as "
                              "JSON or else a string; repeatable")
    args = ap.parse_args(argv)
    suites = list(tasks_lib.SUITE_NAMES) if args.suite == "all" else [args.suite]
    for s in suites:
        tasks_lib.get_suite(s)  # ValueError listing the valid names
    if args.seeds < 0:
        raise ValueError(f"--seeds must be >= 0, got {args.seeds}")
    if not 16 <= args.tile <= 256:
        raise ValueError(f"--tile must be in [16, 256], got {args.tile}")
    cfgs = env_configs(args.tile, args.sets)  # ValueError for a bad --set, before anything renders
    if args.grid:
        write_grid(args.grid, suites, args.tile, cfg=cfgs["grid"])
    if args.seeds:
        ids = [int(x) for x in args.tasks.split(",")] if args.tasks else None
        for s in suites:
            expert_lib.evaluate(s, args.seeds, cfg=cfgs["table"], task_ids=ids)
    if args.gif:
        for s in suites:
            write_gif(args.gif, s, args.gif_task, args.tile, cfg=cfgs["gif"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
