"""Where one control step of the evaluation rollout spends its time (issue 22, item 1).

For each suite (``--suites``, default all four) at the sweep's sizes -- ``--envs`` envs per level
(default 500 = 10 tasks x 50 trials) x ``--levels`` (default the four ``degrade.LEVEL_NAMES``),
so batch ``B = envs x levels`` -- every component of the rollout's control step is timed as its
own ``jit`` of a ``lax.scan`` over ``--steps`` control steps (vmapped over the ``B`` envs, on
the env states of a real reset), compiled ahead of time (compile seconds reported apart) and
warmed up once before the timed calls (median of ``--repeats``):

1. physics: the env's action -> actuator-target map (zero actions) and ``n_substeps`` ``mjx.step``;
2. agentview renders: ``frames_per_step`` renders per control step (the event camera's frames;
   the last one is the RGB observation);
3. wrist render: one per control step, only if the policy uses the wrist (else "—");
4. DVS + PREI: the env's event source step on ``frames_per_step`` frames and the PREI history
   shift (frames: the env's reset render with a +-5 % flicker, so the emulator sees changes);
5. degradation: ``degrade.apply`` of each env's agentview image at its level, once per replan
   (the rollout degrades the image the policy sees), as eval/rollout.py vmaps it;
6. policy: the ``--config`` experiment preset's policy (``configs.get``; random weights,
   ``use_events=True``) on a ``B``-row
   ``synthetic_batch``, once per replan (every ``chunk_len`` = K control steps);
7. the whole env step (``Env.step`` vmapped, zero actions);
8. the whole rollout (``eval.rollout.make_rollout`` + ``eval.sweep.precompile``, called as
   ``sweep.run_suite`` calls it) for ``--steps`` steps, divided by the steps.

Rows 5-6 run as many calls as the rollout makes in ``--steps`` steps (``ceil(steps / K)``, the
rollout here has no wait steps, so every timed step is a policy step) and are divided by the
steps too, so all rows are milliseconds of one control step of the whole batch, comparable with
row 8; "other / host" is row 8 minus the sum of rows 1-6 (the rollout's bookkeeping, the done
masks, the cond / scan overheads and what fuses differently).  It can come out negative: each
part runs in its own fusion, and the physics solver's iterations depend on the actions (zero
here, the random policy's in the rollout).  Only the first scene group of
each suite (``tasks.scene_groups``; long has three) is measured unless ``--group-index`` says
otherwise; the output says which.  Image size: the policy config's unless ``--image-size``.
``--set policy.FIELD=VALUE`` (repeatable) changes a field of the preset's policy, as in run_all.py
(``--image-size`` applies on top).  ``--collisions full coarse`` measures each suite under both
collision models (``coarse``: ``tasks.coarse_collisions``, the default; ``full``: every drawn geom collides) and adds a table setting their
physics and whole rollout rows side by side.

    python experiments/bench_breakdown.py --config small --suites spatial object goal long \\
        --envs 500 --steps 20 --json results/breakdown_<card>.json                 # GPU, sweep sizes
    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false python experiments/bench_breakdown.py \\
        --config tiny --suites spatial --envs 2 --levels clean ll_severe --steps 2 --image-size 16 \\
        --repeats 1                                                                 # CPU smoke run
    python experiments/bench_breakdown.py --config small --set policy.use_wrist=true --suites goal  # GPU, + wrist
    python experiments/bench_breakdown.py --config small --suites spatial --collisions full coarse  # GPU

PREDICTIONS (written before the first GPU run, kept as made; BENCHMARKS.md has the H200 measurement
of 2026-12-24 beside them: rollout 437 ms, physics 413 ms at zero actions, renders 65 ms, DVS + PREI
59 ms, policy 13 ms per control step) for ``--config small`` (128 px, no wrist, K = 8, 8-frame PREI
history, 10 physics sub-steps and 5 agentview frames per control step) at B = 500 x 4 = 2,000 on an
H100 / H200, spatial, derived from BENCHMARKS.md:

* whole rollout step (8): ~450 ms.  The split sweep ran spatial at 4,412 env control steps/s
  with 2,000 envs per call (H200): 2,000 / 4,412 = 453 ms per batch step (object 540, goal 467;
  long's first group ran 600 envs per call at 3,762/s; at 2,000 envs, if throughput-bound,
  ~530 ms).  8,000 episodes in 748.5 s = 3,634 env steps/s over all suites.
* agentview renders (2): ~125 ms (~28 %).  bench_env's (b) - (a) at 4,096 envs on the H100
  tabletop is 20 us per env for 2 renders (~100k images/s); bench_render's tiled caster on the
  65-geom goal scene 83k images/s; spatial (63 geoms) ~80k/s -> 10,000 images per step.
* DVS + PREI (4): ~60 ms (~13 %).  bench_env (c) - (b) at 4,096 is 70 us per env step, of which
  ~40 us are the 4 extra renders: ~30 us per env for the emulator and PREI.
* policy (6): ~150-250 ms per call, ~20-30 ms per control step (~5 %).  bench_model's small
  train step (3x a forward, bf16) takes 18.14 ms at batch 64, so a forward is ~6 ms per 64
  rows, ~190 ms at 2,000 in bf16; the rollout runs f32 (TF32 matmuls) and skips the event head
  (15 % of the forward FLOPs, ``flops.forward_flops``: 5.6 GFLOP per row with it).
* degradation (5): < 1 ms per control step (~0.1 %).  bench_env (d) - (c): 9 us per env step
  for four levels, ~2 us per image, ~5 ms per call of 2,000 images, once per 8 steps.
* physics (1): the rest, ~200-250 ms (~50 %).  The tabletop's (a) is 38-45 us per env step at
  1k-4k envs; spatial has 5x its constraint rows (4,732 vs 936) and 5x its contact slots, so ~3x
  per env step (~110-125 us) is what the 453 ms leaves; object (74 dofs) more.
* whole env step (7): ~400-430 ms (1 + 2 + 4); other / host: ~0-5 %.

(The issue's "~31k images/s in the env" figure is not in BENCHMARKS.md; the render figure above
is derived from bench_env's and bench_render's rows instead.)
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx
from mujoco import mjx

import configs
from eventvla_jax import degrade
from eventvla_jax.eval import rollout as rollout_lib
from eventvla_jax.eval.sweep import precompile, sweep_episodes
from eventvla_jax.model import EventVLAPolicy, WordTokenizer
from eventvla_jax.model.policy import synthetic_batch
from eventvla_jax.pipeline.jsonio import write_json_atomic
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import ACTION_DIM, EnvConfig

SUITES = ("spatial", "object", "goal", "long")
# (key, label) of every table row, in order; the sum and "other" rows are derived
COMPONENTS = (("physics", "1. physics"), ("agentview", "2. agentview renders"), ("wrist", "3. wrist render"),
              ("dvs", "4. DVS + PREI update"), ("degrade", "5. degradation"), ("policy", "6. policy"))
WHOLE = (("env_step", "7. whole env step (zero actions)"), ("rollout", "8. whole rollout step"))
COLLISIONS = ("coarse", "full")  # the suites' collision models (--collisions; EnvConfig.collisions)
SUM_LABEL, OTHER_LABEL = "sum of 1-6", "other / host (8 - sum of 1-6)"


# ----------------------------------------------------------------------------- the timed functions
# Each returns a jitted function of (batched inputs) -> a small output that depends on all the
# work (so XLA drops none of it as dead code); inputs that would make a scan body loop-invariant
# are perturbed by a traced zero ``eps`` times the step index (XLA cannot hoist the work out).


def physics_fn(env, steps: int):
    """``(data (B,) mjx.Data, actions (B, 7)) -> qpos (B, nq)`` after ``steps`` control steps of
    ``env.targets`` + ``n_substeps`` ``mjx.step`` each (Env._physics without the renders)."""
    mx, n_sub = env.mx, env.cfg.n_substeps

    def one(d, a):
        def control(d, _):
            d = d.replace(ctrl=env.targets(d, a))
            return jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d, None, length=n_sub)[0], None

        return jax.lax.scan(control, d, None, length=steps)[0].qpos

    return jax.jit(jax.vmap(one))


def render_fn(env, camera: str, per_step: int, steps: int):
    """``(data (B,), eps ()) -> (B,)`` mean pixel of ``steps x per_step`` renders of ``camera``
    (H, W, 3) per env; geom positions moved by ``eps * frame index`` (eps = 0: the same image)."""

    def one(d, eps):
        def frame(acc, n):
            img = env._render_obs(d.replace(geom_xpos=d.geom_xpos + eps * n), camera)
            return acc + jnp.mean(img), None

        return jax.lax.scan(frame, jnp.float32(0), jnp.arange(steps * per_step, dtype=jnp.float32))[0]

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def dvs_fn(env, steps: int):
    """``(dvs (B,) DVSState, prei (B, T_h, H, W, 3), rgb (B, H, W, 3)) -> prei (B, T_h, H, W, 3)``:
    ``steps`` updates of the env's DVS source on ``frames_per_step`` frames (``rgb`` times a
    +-5 % flicker) at the env's frame times (Env._step), each shifting the PREI history."""
    src = dict(env._sources)["prei"]
    n_fr, n_sub = env.cfg.frames_per_step, env.cfg.n_substeps
    step_us, frame_steps = env._step_us, env._frame_steps
    offs = (jnp.arange(1, n_fr + 1, dtype=jnp.int32) * frame_steps - 1) * step_us

    def one(dvs, hist, rgb):
        def body(carry, k):
            dvs, hist = carry
            n = (k * n_fr + jnp.arange(n_fr)).astype(jnp.float32)
            frames = jnp.clip(rgb[None] * (1.0 + 0.05 * jnp.sin(0.9 * n))[:, None, None, None], 0.0, 1.0)
            m, dvs = src.step(dvs, frames, k * (n_sub * step_us) + offs)
            hist = jnp.concatenate([hist[1:], jnp.asarray(m, jnp.float32)[None]], 0)
            return (dvs, hist), None

        return jax.lax.scan(body, (dvs, hist), jnp.arange(steps, dtype=jnp.int32))[0][1]

    return jax.jit(jax.vmap(one))


def degrade_fn(n_calls: int):
    """``(rgb (L, E, H, W, 3), keys (L, E, 2), levels (L,) LowLight) -> ()``: ``n_calls`` degradations
    of every env's image at its level with keys ``fold_in(key, call)`` (vmapped as eval/rollout.py)."""
    deg_env = jax.vmap(lambda img, key, lv: degrade.apply(img, lv, key), in_axes=(0, 0, None))
    deg_grid = jax.vmap(deg_env, in_axes=(0, 0, 0))

    def run(rgb, keys, levels):
        def body(acc, k):
            kk = jax.vmap(jax.vmap(lambda x: jax.random.fold_in(x, k)))(keys)
            return acc + jnp.mean(deg_grid(rgb, kk, levels)), None

        return jax.lax.scan(body, jnp.float32(0), jnp.arange(n_calls, dtype=jnp.int32))[0]

    return jax.jit(run)


def policy_fn(graphdef, n_calls: int):
    """``(params, batch (B rows), eps ()) -> ()``: ``n_calls`` policy calls
    (``rollout.policy_actions``, events on) on ``batch`` with ``rgb + eps * call``."""

    def run(params, batch, eps):
        def body(acc, k):
            b = batch.replace(rgb=batch.rgb + eps * k)
            return acc + jnp.mean(rollout_lib.policy_actions(graphdef, params, b, True)), None

        return jax.lax.scan(body, jnp.float32(0), jnp.arange(n_calls, dtype=jnp.float32))[0]

    return jax.jit(run)


def env_step_fn(env, steps: int):
    """``(state (B,) State, actions (B, 7)) -> (t (B,), ())``: ``steps`` vmapped ``Env.step``; every
    observation is folded into the output (as bench_env.py does, else XLA drops the renders)."""

    def run(state, actions):
        def body(carry, _):
            st, acc = carry
            st = jax.vmap(env.step)(st, actions)
            return (st, acc + sum(jnp.mean(v) for v in jax.tree.leaves(st.obs))), None

        (st, acc), _ = jax.lax.scan(body, (state, jnp.float32(0)), None, length=steps)
        return st.t, acc

    return jax.jit(run)


def timed(fn, args, repeats: int) -> tuple:
    """``(compile s, run s)`` of a jitted ``fn(*args)``: AOT compile, one warm-up call, then the
    median of ``repeats`` calls (to completion)."""
    t0 = time.perf_counter()
    exe = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(exe(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(exe(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs)


# ----------------------------------------------------------------------------- one suite


def episode_inputs(env, envs: int, n_levels: int, seed: int, key_ids):
    """The sweep's episodes for ``envs`` envs per level: ``(task_idx (E,) int32, keys (L, E, 2)
    uint32)`` -- ``sweep.sweep_episodes`` of enough trials per task, ``envs`` of them spread
    evenly over the tasks, the same keys at every level (paired, as ``run_suite``)."""
    trials = -(-envs // env.num_tasks)
    t_idx, keys = sweep_episodes(seed, range(env.num_tasks), trials, key_ids, num_tasks=env.num_tasks)
    sel = (np.arange(envs) * len(t_idx)) // envs
    return t_idx[sel], np.broadcast_to(keys[sel][None], (n_levels,) + keys[sel].shape)


def breakdown_suite(suite: str, group, model, tok, a, collisions: str = "coarse") -> list:
    """Time every component for ``suite``'s scene ``group`` (None: the shared scene) under the collision
    model ``collisions`` ("coarse", the default: ``tasks.coarse_collisions``, or "full"); returns rows
    ``{"component", "label", "ms_per_step", "compile_s", "ms_per_call", "calls"}`` (ms of one
    control step of the whole batch; None for a component not run)."""
    pcfg = model.cfg
    graphdef, params = nnx.split(model)
    env_cfg = EnvConfig(image_size=pcfg.image_size, history=pcfg.history_len, render_wrist=pcfg.use_wrist,
                        events=True, event_camera=pcfg.event_camera, collisions=collisions)
    env = rollout_lib.suite_env(suite, env_cfg, tasks=group)
    tag = suite if collisions == "coarse" else f"{suite} ({collisions})"  # progress lines
    n_lv, e = len(a.levels), a.envs
    b = n_lv * e
    levels = degrade.stack_levels(a.levels)
    task_idx, keys = episode_inputs(env, e, n_lv, a.seed, group)
    # the rollout's key split: reset key, degradation key
    k_reset, k_deg = jax.vmap(jax.vmap(lambda k: tuple(jax.random.split(k))))(jnp.asarray(keys))
    state = env.reset_batch(k_reset.reshape(b, 2), np.tile(task_idx, n_lv))
    zeros = jnp.zeros((b, ACTION_DIM), jnp.float32)
    eps = jnp.float32(0)
    ro = rollout_lib.make_rollout(env, model, rollout_lib.RolloutConfig(max_steps=a.steps, wait_steps=0),
                                  tokenizer=tok)
    calls = -(-a.steps // ro.replan)
    rgb_grid = state.obs["rgb"].reshape((n_lv, e) + state.obs["rgb"].shape[1:])
    batch = synthetic_batch(pcfg, jax.random.PRNGKey(a.seed), b, with_targets=False)
    jobs = {
        "physics": (physics_fn(env, a.steps), (state.data, zeros), None),
        "agentview": (render_fn(env, "agentview", env.cfg.frames_per_step, a.steps), (state.data, eps), None),
        "wrist": (render_fn(env, "wrist", 1, a.steps), (state.data, eps), None) if pcfg.use_wrist else None,
        "dvs": (dvs_fn(env, a.steps), (state.info["dvs"], state.obs["prei"], state.obs["rgb"]), None),
        "degrade": (degrade_fn(calls), (rgb_grid, k_deg, levels), calls),
        "policy": (policy_fn(graphdef, calls), (params, batch, eps), calls),
        "env_step": (env_step_fn(env, a.steps), (state, zeros), None),
    }
    rows = []
    for name, label in COMPONENTS + WHOLE[:1]:
        job = jobs[name]
        row = {"component": name, "label": label, "ms_per_step": None, "compile_s": None, "ms_per_call": None,
               "calls": None}
        if job is not None:
            fn, args, n_calls = job
            c, t = timed(fn, args, a.repeats)
            row.update(ms_per_step=1e3 * t / a.steps, compile_s=c,
                       ms_per_call=1e3 * t / n_calls if n_calls else None, calls=n_calls)
        rows.append(row)
        _progress(tag, row)
    # the whole rollout, compiled as the sweep does and called as run_suite calls it
    compile_s = precompile(ro, params, a.levels, e).total
    run = lambda: jax.block_until_ready(ro(params, keys, task_idx, levels))  # noqa: E731
    run()  # warm-up
    runs = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        res = run()
        runs.append(time.perf_counter() - t0)
    plans = int(res.plans)
    if plans != calls:
        raise RuntimeError(f"the rollout made {plans} policy calls in {a.steps} steps, expected {calls} "
                           "(envs done early?)")
    rows.append({"component": "rollout", "label": WHOLE[1][1], "ms_per_step": 1e3 * statistics.median(runs) / a.steps,
                 "compile_s": compile_s, "ms_per_call": None, "calls": plans})
    _progress(tag, rows[-1])
    meta = {"suite": suite, "collisions": collisions, "tasks": list(group) if group is not None else None, "B": b,
            "replan": ro.replan, "n_substeps": env.cfg.n_substeps, "frames_per_step": env.cfg.frames_per_step}
    return [dict(meta, **r) for r in rows]


def _progress(suite, row):
    ms = "—" if row["ms_per_step"] is None else f"{row['ms_per_step']:.3f} ms / step, compile {row['compile_s']:.1f} s"
    print(f"  {suite}: {row['label']}: {ms}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- output


def derived(rows: list) -> dict:
    """``{"sum": ms, "whole": ms, "other": ms}`` of one suite's rows (sum of components 1-6)."""
    by = {r["component"]: r for r in rows}
    s = sum(by[k]["ms_per_step"] or 0.0 for k, _ in COMPONENTS)
    whole = by["rollout"]["ms_per_step"]
    return {"sum": s, "whole": whole, "other": whole - s}


def format_table(rows: list) -> str:
    """Markdown table of one suite's rows: component | ms per control step | % of whole | compile s."""
    d = derived(rows)
    pct = lambda ms: f"{100.0 * ms / d['whole']:.1f} %"  # noqa: E731
    r0 = rows[0]
    k, b = r0["replan"], r0["B"]
    extra = {"physics": f" ({r0['n_substeps']} x mjx.step)", "agentview": f" ({r0['frames_per_step']} per step)",
             "degrade": f" (B = {b}, once per replan)", "policy": f" (B = {b}, once per K = {k} steps)"}
    out = ["| component | ms per control step | % of whole rollout step | compile (s) |", "|---|---|---|---|"]
    for r in rows:
        label = r["label"] + extra.get(r["component"], "")
        if r["ms_per_call"] is not None:
            label += f"; {r['ms_per_call']:.3f} ms per call, {r['calls']} call(s)"
        if r["ms_per_step"] is None:
            out.append(f"| {label} | — | — | — |")
            continue
        out.append(f"| {label} | {r['ms_per_step']:.3f} | {pct(r['ms_per_step'])} | {r['compile_s']:.1f} |")
        if r["component"] == COMPONENTS[-1][0]:
            out.append(f"| **{SUM_LABEL}** | {d['sum']:.3f} | {pct(d['sum'])} | |")
    out.append(f"| {OTHER_LABEL} | {d['other']:.3f} | {pct(d['other'])} | |")
    return "\n".join(out)


def format_collisions(rows: list) -> str:
    """Markdown table setting each suite's collision models side by side: physics (row 1) and the whole
    rollout step (row 8) in ms per control step, and each one's speed-up over the suite's full model (rows
    without a ``collisions`` field, made before the coarse model became the default, are full)."""
    by = {}
    for r in rows:
        if r["component"] in ("physics", "rollout"):
            by.setdefault(r["suite"], {}).setdefault(r.get("collisions", "full"), {})[r["component"]] = r["ms_per_step"]
    out = ["| suite | collisions | physics (ms / step) | speed-up | whole rollout step (ms / step) | speed-up |",
           "|---|---|---|---|---|---|"]
    for suite, models in by.items():
        base = models.get("full", {})
        for name, ms in models.items():
            cells = []
            for k in ("physics", "rollout"):
                v, b0 = ms.get(k), base.get(k)
                cells.append("—" if v is None else f"{v:.3f}")
                cells.append(f"{b0 / v:.2f}x" if v and b0 else "—")
            out.append(f"| {suite} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(out)


# ----------------------------------------------------------------------------- CLI


def parse_args(argv=None) -> argparse.Namespace:
    """Parse and validate every argument (SystemExit with the valid choices) before anything compiles."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="small",
                    help=f"experiment preset whose policy runs with random weights, one of {list(configs.names())}")
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--levels", nargs="+", default=list(degrade.LEVEL_NAMES))
    ap.add_argument("--envs", type=int, default=500, help="envs per level (default 500 = 10 tasks x 50 trials)")
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed scan")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per component (median)")
    ap.add_argument("--image-size", type=int, default=None, help="agentview / policy image size (default: the config's)")
    ap.add_argument("--group-index", type=int, default=0,
                    help="which of each suite's scene groups (tasks.scene_groups) to measure (default: the first)")
    ap.add_argument("--collisions", nargs="+", default=["coarse"],
                    help=f"collision model(s) to measure, side by side, of {list(COLLISIONS)} (coarse: the "
                         "default, tasks.coarse_collisions; full: every drawn geom collides)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="rows, rewritten after every suite and collision model")
    add_set_argument(ap, help="override a field of the --config preset's policy: policy.FIELD=VALUE, VALUE read "
                              "as JSON or else a string; repeatable (--image-size applies on top)")
    a = ap.parse_args(argv)
    bad = [s for s in a.suites if s not in SUITES]
    if bad:
        raise SystemExit(f"--suites: unknown suite(s) {bad}; valid: {list(SUITES)}")
    rollout_lib.check_suites(a.suites)
    bad = [lv for lv in a.levels if lv not in degrade.LEVEL_NAMES]
    if bad:
        raise SystemExit(f"--levels: unknown level(s) {bad}; valid: {list(degrade.LEVEL_NAMES)}")
    bad = [c for c in a.collisions if c not in COLLISIONS]
    if bad:
        raise SystemExit(f"--collisions: unknown collision model(s) {bad}; valid: {list(COLLISIONS)}")
    for name in ("suites", "levels", "collisions"):
        v = getattr(a, name)
        if len(set(v)) != len(v):
            raise SystemExit(f"--{name} names one twice: {v}")
    for name in ("envs", "steps", "repeats"):
        if getattr(a, name) < 1:
            raise SystemExit(f"--{name} must be a positive int, got {getattr(a, name)}")
    try:
        pcfg = apply_experiment_overrides(configs.get(a.config), a.sets).policy
        if a.image_size is not None:
            pcfg = pcfg.replace(image_size=a.image_size)
        EnvConfig(image_size=pcfg.image_size, history=pcfg.history_len)
    except ValueError as e:
        raise SystemExit(f"--config / --image-size / --set: {e}")
    a.policy_cfg = pcfg
    a.groups = {}
    for s in a.suites:
        groups = tasks_lib.scene_groups(s)
        if not 0 <= a.group_index < len(groups):
            raise SystemExit(f"--group-index {a.group_index}: suite {s} has {len(groups)} scene group(s) "
                             f"{groups} (valid: 0..{len(groups) - 1})")
        a.groups[s] = (groups[a.group_index], len(groups))
        horizon = rollout_lib.suite_horizon(s)
        if a.steps > horizon:
            raise SystemExit(f"--steps {a.steps} exceeds suite {s}'s episode horizon {horizon}")
    return a


def main(argv=None) -> dict:
    a = parse_args(argv)
    pcfg = a.policy_cfg
    dev = jax.devices()[0].device_kind
    model = EventVLAPolicy(pcfg, rngs=nnx.Rngs(a.seed))
    b = a.envs * len(a.levels)
    settings = {"device": dev, "jax": jax.__version__, "config": a.config, "image_size": pcfg.image_size,
                "use_wrist": pcfg.use_wrist, "envs": a.envs, "levels": list(a.levels), "B": b, "steps": a.steps,
                "repeats": a.repeats, "group_index": a.group_index, "seed": a.seed, "collisions": list(a.collisions)}
    if a.sets:
        settings["sets"] = list(a.sets)
    header = (f"## Rollout step breakdown — {dev}, jax {jax.__version__}, B = {a.envs} envs x {len(a.levels)} levels "
              f"= {b:,}, {a.steps} control steps, config {a.config}{''.join(' --set ' + x for x in a.sets)} "
              f"({pcfg.image_size} px, K = {pcfg.chunk_len}, "
              f"{'wrist' if pcfg.use_wrist else 'no wrist'}, random weights), median of {a.repeats}")
    rows, tables = [], []
    for suite in a.suites:
        group, n_groups = a.groups[suite]
        tok = WordTokenizer.from_instructions(sorted(t.instruction for t in tasks_lib.get_suite(suite)))
        where = ("its shared scene" if group is None else
                 f"scene group {a.group_index} of {n_groups} (tasks {', '.join(map(str, group))}); "
                 "only this group measured")
        for coll in a.collisions:
            srows = breakdown_suite(suite, group, model, tok, a, collisions=coll)
            rows.extend(srows)
            tables.append(f"### {suite}, {coll} collisions — {where}\n\n{format_table(srows)}")
            if a.json:
                write_json_atomic(a.json, {"settings": settings, "rows": rows})
    if len(a.collisions) > 1:
        tables.append("### collision models side by side\n\n" + format_collisions(rows))
    print("\n" + header + "\n")
    print("\n\n".join(tables))
    return {"settings": settings, "rows": rows}


if __name__ == "__main__":
    main()
