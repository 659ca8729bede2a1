"""Look at the task suites: a PNG grid of every task's initial agentview scene, the scripted expert's
per-task success table, and optionally a GIF per suite of the expert solving one task shown as
RGB | LL-Severe (``degrade.apply``) | PREI.

    python experiments/show_tasks.py --grid docs/tasks_grid.png --tile 64
    python experiments/show_tasks.py --suite object --seeds 2            # expert success table
    python experiments/show_tasks.py --suite goal --gif docs/ --tile 64   # events on: slow on a CPU

Rows of the grid are the suites (spatial, object, goal, long), columns the ten tasks in registry order.
The success table runs the expert with rendering at 16 px, no wrist view and no events (the expert is
privileged: it reads the MJX state), all ``seeds x tasks`` episodes in one vmapped batch.
"""
from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from eventvla_jax import degrade  # noqa: E402
from eventvla_jax.sim import expert as expert_lib  # noqa: E402
from eventvla_jax.sim import tasks as tasks_lib  # noqa: E402
from eventvla_jax.sim.env import EnvConfig  # noqa: E402


def initial_scenes(suite: str, tile: int, seed: int = 0) -> np.ndarray:
    """(10, tile, tile, 3) float32 agentview images of the ten tasks' initial states."""
    env = tasks_lib.make_suite_env(suite, EnvConfig(image_size=tile, render_wrist=False, events=False))
    keys = jax.random.split(jax.random.PRNGKey(seed), env.num_tasks)
    st = env.reset_batch(keys, np.arange(env.num_tasks))
    return np.asarray(st.obs["rgb"])


def write_grid(path: str, suites, tile: int, pad: int = 2) -> None:
    from PIL import Image

    rows = [initial_scenes(s, tile) for s in suites]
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


def write_gif(out_dir: str, suite: str, task: int, tile: int, seed: int = 0, every: int = 2) -> str:
    """GIF of the expert solving ``task`` of ``suite``: RGB | LL-Severe | PREI (latest map) per frame."""
    from PIL import Image

    cfg = EnvConfig(image_size=tile, render_wrist=False, events=True)
    env = tasks_lib.make_suite_env(suite, cfg)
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
    args = ap.parse_args(argv)
    suites = list(tasks_lib.SUITE_NAMES) if args.suite == "all" else [args.suite]
    for s in suites:
        tasks_lib.get_suite(s)  # ValueError listing the valid names
    if args.seeds < 0:
        raise ValueError(f"--seeds must be >= 0, got {args.seeds}")
    if not 16 <= args.tile <= 256:
        raise ValueError(f"--tile must be in [16, 256], got {args.tile}")
    if args.grid:
        write_grid(args.grid, suites, args.tile)
    if args.seeds:
        ids = [int(x) for x in args.tasks.split(",")] if args.tasks else None
        for s in suites:
            expert_lib.evaluate(s, args.seeds, task_ids=ids)
    if args.gif:
        for s in suites:
            write_gif(args.gif, s, args.gif_task, args.tile)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
