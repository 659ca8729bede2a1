"""How far a task's episode in its task-group scene drifts from the same episode in the shared scene.

``make_suite_env(suite, tasks=group)`` (``--split``, the default of eval_experts / eval_cross / bench_sweep)
drops the other groups' parked objects.  A key starts a task in the same state in both scenes;
afterwards the physics differs only through the solver, whose line search is shared by all dofs
of an env.  This script rolls the scripted expert over the same ``--seeds`` episodes of one task
in both scenes (one jitted ``lax.scan`` each) and prints, at a few control steps, the largest
distance between the two runs' TCPs and between the positions of the task's posed objects (mm),
and whether each run has succeeded by then.  Both runs render 16 px agentview only, no events;
``--set FIELD=VALUE`` (repeatable; ``SECTION.FIELD=VALUE`` for a nested config) overrides a field of that
env config (``sim.env.EnvConfig``), checked before anything compiles.

    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false python experiments/check_split_scene.py \\
        --suite long --task white_mug_plate_pudding_right --seeds 2 --steps 300      # CPU, ~3 min
    python experiments/check_split_scene.py --suite long --task 6 --set physics_dt=0.0025   # finer physics steps
"""
from __future__ import annotations

import argparse

import jax
import numpy as np

from eventvla_jax.eval.sweep import trial_keys
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import expert as expert_lib
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import EnvConfig


def env_config(sets=()) -> EnvConfig:
    """Both runs' env config: 16 px agentview only, no events, then the ``--set`` items ``sets`` (ValueError for a
    bad value or an unknown field, listing the valid ones)."""
    return apply_sets(EnvConfig(image_size=16, render_wrist=False, events=False), sets)


def trajectories(env, ex, task: int, keys, steps: int):
    """(TCP (E, S, 3), body positions (E, S, nbody, 3), success (E, S)) of the expert's episodes."""

    def one(key):
        st = env.reset(key, task)

        def body(carry, _):
            st, es = carry
            a, es = ex.action(es, st)
            st = env.step(st, a)
            return (st, es), (st.data.site_xpos[env.info.tcp_site], st.data.xpos, st.success)

        _, out = jax.lax.scan(body, (st, ex.init(st)), None, length=steps)
        return out

    return jax.device_get(jax.jit(jax.vmap(one))(keys))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="long")
    ap.add_argument("--task", default="white_mug_plate_pudding_right", help="task name or index")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=300, help="control steps per episode")
    ap.add_argument("--seed", type=int, default=0)
    add_set_argument(ap, help="override a field of the env config (EnvConfig): FIELD=VALUE or SECTION.FIELD=VALUE, "
                              "VALUE read as JSON or else a string; repeatable")
    a = ap.parse_args(argv)
    task = tasks_lib.task_indices_of(a.suite, [int(a.task) if a.task.isdigit() else a.task])[0]
    if a.seeds < 1 or a.steps < 1:
        raise SystemExit("--seeds and --steps must be >= 1")
    group = next(g for g in tasks_lib.task_groups(a.suite) if task in g)
    if len(group) == len(tasks_lib.get_suite(a.suite)):
        raise SystemExit(f"suite {a.suite!r} is one task group: its split run is the shared scene")
    try:
        cfg = env_config(a.sets)
    except ValueError as e:
        raise SystemExit(str(e))
    full = tasks_lib.make_suite_env(a.suite, cfg)
    sub = tasks_lib.make_suite_env(a.suite, cfg, tasks=group)
    _, keys = trial_keys(a.seed, [task], a.seeds)  # the sweep's / eval_experts' keys, suite-level task index
    tf, xf, okf = trajectories(full, expert_lib.make_expert(full, a.suite), task, keys, a.steps)
    ts, xs, oks = trajectories(sub, expert_lib.make_expert(sub, a.suite, tasks=group), group.index(task), keys, a.steps)
    names = [p.name for p in tasks_lib.get_suite(a.suite)[task].poses]
    bf = [full.mj_model.body(n).id for n in names]
    bs = [sub.mj_model.body(n).id for n in names]
    d_tcp = np.linalg.norm(tf - ts, axis=-1).max(0) * 1e3  # (S,) mm, worst episode
    d_obj = np.linalg.norm(xf[:, :, bf] - xs[:, :, bs], axis=-1).max((0, 2)) * 1e3
    name = tasks_lib.get_suite(a.suite)[task].name
    print(f"\n## {a.suite}/{name}: group scene {group} vs the shared scene, {a.seeds} episode(s), "
          f"{jax.devices()[0].device_kind}, jax {jax.__version__}\n")
    print("| control step | max abs TCP distance (mm) | max abs object distance (mm) | solved (shared / group) |")
    print("|---|---|---|---|")
    marks = sorted({s for s in (10, 50, 100, 150, 200, 250, a.steps) if s <= a.steps})
    for s in marks:
        print(f"| {s} | {d_tcp[s - 1]:.4f} | {d_obj[s - 1]:.4f} | {int(okf[:, s - 1].sum())} / {int(oks[:, s - 1].sum())} |")
    print(f"\nlargest over all steps: TCP {d_tcp.max():.4f} mm, objects {d_obj.max():.4f} mm")
    return {"tcp_mm": d_tcp, "objects_mm": d_obj, "solved_shared": okf, "solved_group": oks}


if __name__ == "__main__":
    main()
