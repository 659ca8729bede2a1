"""Env speed: control steps per second at several batch sizes, five pipelines side by side.

(a) physics only — ``n_substeps`` ``mjx.step`` per control step, vmapped (the same model);
(b) + agentview and wrist RGB (the env with events off);
(c) + the event camera (frames at the sub-steps -> DVS emulator -> PREI history);
(d) + degradation of the RGB observation at all four LIBERO-Cross levels;
(e) (c) with interpolated event sub-frames (``EnvConfig.event_frames="interp"``: one agentview render per
    control step instead of ``frames_per_step``, the DVS frames between interpolated in log intensity).

Every pipeline is one ``jit`` of a ``lax.scan`` over ``--steps`` control steps with random
actions, vmapped over ``--envs`` environments; compile time is reported separately.

    python experiments/bench_env.py --envs 256 1024 4096              # GPU
    python experiments/bench_env.py --envs 4 --size 32 --steps 5      # CPU smoke run
    python experiments/bench_env.py --envs 1024 --suite goal --set dvs.threshold_on=0.3 --set shadows=true

Scene: a suite's shared scene when ``--suite`` is given and the task registry exists,
otherwise a small tabletop (gripper, table, bowl, plate, cube, cookie box) with a
lift-the-cube task.  ``--set FIELD=VALUE`` (repeatable; ``SECTION.FIELD=VALUE`` for a nested config such as
``dvs``) overrides a field of the env config (``sim.env.EnvConfig``) that ``--size`` builds, for every
pipeline ((b) then runs it with events off, (c) and (d) with events on).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from mujoco import mjx

from eventvla_jax import degrade
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import scene


def scene_size(m) -> dict:
    """Static per-step size of an MJX model: geoms, dofs, contact slots and constraint rows.

    MJX has no broadphase: every candidate geom pair's contacts and their pyramidal friction
    rows are computed and solved at every physics step, active or not, so ``nefc`` drives the
    solver's cost."""
    d = mjx.make_data(m)
    impl = getattr(d, "_impl", d)  # mjx >= 3.3 keeps contact / efc arrays in the JAX impl
    return {"ngeom": int(m.ngeom), "nv": int(m.nv), "ncon": int(impl.contact.dist.shape[0]),
            "nefc": int(impl.efc_J.shape[0])}


def default_env(cfg: env_lib.EnvConfig) -> env_lib.Env:
    objects = ["cube", "black_bowl", "plate", "cookie_box"]
    model, info = scene.build_scene(objects)
    adr = info.qpos_adr["cube"]

    def init_fn(key, qpos0):
        return qpos0.at[adr:adr + 2].add(jax.random.uniform(key, (2,), minval=-0.02, maxval=0.02))

    def success_fn(info_, data):
        return data.qpos[adr + 2] > 0.1

    return env_lib.Env(model, info, [env_lib.TaskSpec("lift_cube", "lift the cube", init_fn, success_fn)], cfg)


def make_env(suite, cfg, collisions=None, task_subset=None):
    if suite:
        from eventvla_jax.sim import tasks

        return tasks.make_suite_env(suite, cfg, coarse=None if collisions is None else collisions == "coarse",
                                    tasks=task_subset)
    if collisions is not None or task_subset:
        raise ValueError("--collisions and --tasks need --suite (both are properties of a suite's scenes)")
    return default_env(cfg)


def env_configs(size: int, sets=()) -> dict:
    """``{"b": events off, "c": events on, "e": events on, interpolated sub-frames}``: the ``size`` px env config
    (agentview and wrist) with the ``--set`` items ``sets`` applied, then the pipeline's event switches
    (ValueError for a bad value or an unknown field)."""
    base = apply_sets(env_lib.EnvConfig(image_size=size, render_wrist=True, events=False), sets)
    return {"b": dataclasses.replace(base, events=False), "c": dataclasses.replace(base, events=True),
            "e": dataclasses.replace(base, events=True, event_frames="interp")}


def _task_arg(s: str):
    return int(s) if s.isdigit() else s


def physics_rollout(env, n_envs, steps):
    """The env's own control loop without rendering, events or observations: reset, then per
    control step the env's action -> actuator-target mapping and ``n_substeps`` ``mjx.step``
    (same random actions as the other pipelines)."""
    mx, n_sub = env.mx, env.cfg.n_substeps

    def run(key):
        k_reset, k_act, _ = jax.random.split(key, 3)
        d = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs), jnp.zeros(n_envs, jnp.int32)).data
        acts = jax.random.uniform(k_act, (steps, n_envs, env_lib.ACTION_DIM), minval=-1, maxval=1)

        def one_env(d, acts):  # the env's structure: vmap outside, scans inside
            def control(d, a):
                d = d.replace(ctrl=env.targets(d, a))
                return jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d, None, length=n_sub)[0], None

            return jax.lax.scan(control, d, acts)[0].qpos

        return jax.vmap(one_env, in_axes=(0, 1))(d, acts)

    return jax.jit(run)


def env_rollout(env, n_envs, steps, levels=None):
    def run(key):
        k_reset, k_act, k_deg = jax.random.split(key, 3)
        st = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs), jnp.zeros(n_envs, jnp.int32))
        acts = jax.random.uniform(k_act, (steps, n_envs, env_lib.ACTION_DIM), minval=-1, maxval=1)

        def control(carry, inp):
            st, acc = carry
            a, k = inp
            st = jax.vmap(env.step)(st, a)
            # fold every observation into the output: otherwise XLA drops the unused loop-carried
            # renders / event maps as dead code and (b), (c) would time physics only
            acc = acc + sum(jnp.mean(v) for v in jax.tree.leaves(st.obs))
            if levels is not None:  # all four levels of every env's RGB observation
                deg = jax.vmap(degrade.apply, in_axes=(None, 0, None))(st.obs["rgb"], levels, k)
                acc = acc + deg.mean()
            return (st, acc), None

        keys = jax.random.split(k_deg, steps)
        (st, acc), _ = jax.lax.scan(control, (st, jnp.float32(0)), (acts, keys))
        return st.t, acc

    return jax.jit(run)


def timed(fn, key, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(key))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.fold_in(key, r + 1)))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def parse_args(argv=None) -> argparse.Namespace:
    """Parse and check every argument (an error naming the bad one) before any scene is built; adds ``cfgs``
    (each pipeline's EnvConfig)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, nargs="+", default=[256, 1024, 4096])
    ap.add_argument("--size", type=int, default=128, help="image size (agentview and wrist)")
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed rollout")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--suite", default=None)
    ap.add_argument("--pipelines", nargs="+", default=["a", "b", "c", "d", "e"], choices=["a", "b", "c", "d", "e"])
    ap.add_argument("--collisions", choices=["coarse", "full"], default=None,
                    help="with --suite: the scene's collision model (default: EnvConfig.collisions, coarse)")
    ap.add_argument("--tasks", nargs="+", type=_task_arg, default=None,
                    help="with --suite: the scene of these tasks only (names or indices; tasks.task_groups)")
    ap.add_argument("--json", type=Path, default=None)
    add_set_argument(ap, help="override a field of the env config (EnvConfig) after --size: FIELD=VALUE or "
                              "SECTION.FIELD=VALUE (e.g. dvs.threshold_on=0.3), VALUE read as JSON or else a string; "
                              "repeatable")
    a = ap.parse_args(argv)
    a.cfgs = env_configs(a.size, a.sets)  # ValueError for a bad --size or --set, before any scene is built
    if not a.suite and (a.collisions is not None or a.tasks):
        raise ValueError("--collisions and --tasks need --suite (both are properties of a suite's scenes)")
    return a


def main(argv=None):
    a = parse_args(argv)
    cfgs = a.cfgs
    envs = {p: make_env(a.suite, cfgs[p], a.collisions, a.tasks) for p in ("b", "c", "e")}
    envs["a"], envs["d"] = envs["b"], envs["c"]
    levels = degrade.stack_levels()
    names = {"a": "physics only", "b": "+ RGB agentview & wrist", "c": "+ event camera & PREI",
             "d": "+ degradation, 4 levels", "e": "(c), interpolated event sub-frames"}
    rows = []
    key = jax.random.PRNGKey(0)
    for n in a.envs:
        for p in a.pipelines:
            if p == "a":
                fn = physics_rollout(envs[p], n, a.steps)
            else:
                fn = env_rollout(envs[p], n, a.steps, levels if p == "d" else None)
            c, t = timed(fn, key, a.repeats)
            rows.append({"envs": n, "pipeline": p, "name": names[p], "compile_s": c, "steps_per_s": n * a.steps / t})
            # the figures go out as soon as they exist: a run cut short by a time limit keeps them
            print(f"  done {n} envs ({p}) {names[p]}: {n * a.steps / t:,.0f} control steps/s, compile {c:.1f} s",
                  file=sys.stderr, flush=True)
    dev = jax.devices()[0].device_kind
    n_sub = envs["a"].cfg.n_substeps
    size = scene_size(envs["a"].mj_model)
    sub = f" tasks {a.tasks}" if a.tasks else ""
    coll = f" ({envs['a'].cfg.collisions} collisions)" if a.suite else ""
    print(f"\nscene: {a.suite or 'default tabletop'}{sub}{coll}: {size['ngeom']} geoms, nv {size['nv']}, {size['ncon']} contact "
          f"slots, {size['nefc']} constraint rows per physics step (MJX evaluates every slot every step)")
    print(f"\n## Env control steps/s — {dev}, jax {jax.__version__}, {a.size}x{a.size}, "
          f"{n_sub} physics sub-steps / control step, {envs['c'].cfg.frames_per_step} event frames / step"
          + "".join(f", --set {x}" for x in a.sets) + "\n")
    print("| envs | pipeline | control steps/s | physics steps/s | compile (s) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['envs']} | ({r['pipeline']}) {r['name']} | {r['steps_per_s']:,.0f} | "
              f"{r['steps_per_s'] * n_sub:,.0f} | {r['compile_s']:.1f} |")
    if a.json:
        sets = {"sets": list(a.sets)} if a.sets else {}
        a.json.write_text(json.dumps({"device": dev, "size": a.size, "scene": size, "rows": rows, **sets}, indent=1))


if __name__ == "__main__":
    main()
