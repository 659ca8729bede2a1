"""Success rates of the scripted experts, per task, with Wilson 95 % intervals.

    python experiments/eval_experts.py --suite all --seeds 50 --json expert_rates.json   # GPU
    python experiments/eval_experts.py --suite goal --seeds 4 --tasks 0,wine_on_cabinet  # CPU check
    python experiments/eval_experts.py --suite long --seeds 50 --batch 128                # chunked
    python experiments/eval_experts.py --suite object --seeds 50 --set layout_shift=0.05  # an EnvConfig field

Each suite is ONE jitted, vmapped rollout (``expert.make_rollout``: env + expert, ``lax.scan`` over
the suite's horizon); all ``tasks x seeds`` episodes of a suite go through it, in chunks of
``--batch`` episodes when given (the last chunk is padded, so one compile serves all chunks).
Episode (task i, seed j) starts from ``fold_in(fold_in(PRNGKey(--seed), i), j)``: a subset of tasks
or a different chunking replays the same episodes.  Rendering is 16 px agentview only, no events
(the expert is privileged: it reads the MJX state).  ``--set FIELD=VALUE`` (repeatable;
``SECTION.FIELD=VALUE`` for a nested config) overrides a field of that env config (``sim.env.EnvConfig``)
after the flags; it is checked before anything compiles.

The table gives per task: successes / N, the rate, its Wilson 95 % interval, the median / max
control step at which the solved episodes succeeded (the margin to the suite's horizon) and, for
the failed episodes, a histogram of the segment the expert was in at the end (``'1:place/lower'``: plan step
1, a place, its lowering segment; see ``expert.segment_labels``).  The exit status is 1 when any
task's rate is below ``--min-rate`` (default 0.95), 0 otherwise.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from eventvla_jax.eval.stats import wilson
from eventvla_jax.eval.sweep import trial_keys
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import expert as expert_lib
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import COLLISION_MODELS, EnvConfig


def select_tasks(suite: str, spec: str) -> list:
    """Task indices of ``suite`` named by ``spec``: comma-separated indices or task names ('' = all).
    Names that belong to no task of this suite are skipped (a name may target another suite)."""
    names = [t.name for t in tasks_lib.get_suite(suite)]
    if not spec:
        return list(range(len(names)))
    out = []
    for item in spec.split(","):
        item = item.strip()
        if item.isdigit():
            i = int(item)
            if not 0 <= i < len(names):
                raise ValueError(f"task index {i} out of range for suite {suite!r} (0..{len(names) - 1})")
            out.append(i)
        elif item in names:
            out.append(names.index(item))
    return sorted(set(out))


def episode_keys(seed: int, task_ids, seeds: int) -> tuple:
    """(keys (E, 2) uint32, tasks (E,) int32) for every (task, seed index) pair, task-major: the
    keys of :func:`eventvla_jax.eval.sweep.trial_keys`, so the experts' episode ``(task, i)`` starts
    as the policy sweep's trial ``i`` of that task."""
    tasks, keys = trial_keys(seed, task_ids, seeds)
    return keys, tasks


def env_config(image_size: int = 16, layout_shift: float = 0.0, sets=()) -> EnvConfig:
    """The experts' env config: ``image_size`` px agentview only, no events, ``layout_shift``, then the ``--set``
    items ``sets`` (ValueError for a bad value or an unknown field, listing the valid ones)."""
    cfg = EnvConfig(image_size=image_size, render_wrist=False, events=False, layout_shift=float(layout_shift))
    return apply_sets(cfg, sets)


def run_suite(suite: str, task_ids, seeds: int, image_size: int = 16, batch: int = 0, seed: int = 0,
              collisions: str = "coarse", split: bool = False, layout_shift: float = 0.0, env_sets=()) -> dict:
    """Roll the suite's expert over ``seeds`` episodes of each task in ``task_ids``.

    split: one env per group of :func:`tasks.task_groups` (each group's scene without the other
    groups' parked objects; same episode keys, so the same starts); default: the shared scene.
    env_sets: ``--set`` items applied to the env config (:func:`env_config`).  collisions: the scene's
    collision model ("coarse", the default, or "full"; ``EnvConfig.collisions``), over any ``--set collisions``.
    Returns {'ok': (E,) bool, 'tasks': (E,) int32 suite task indices, 'phase': (E,) int32 final
    segment index, 'steps': (E,) int32 control steps taken (a solved episode stops at its success
    step), 'horizon': control steps per episode, 'labels': {task index: labels}, 'names': task
    names, 'seconds': wall time incl. compile, 'compile_seconds': the first chunk's time (of every
    group, summed, with split)}.
    """
    task_ids = list(task_ids)
    groups = tasks_lib.scene_groups(suite, task_ids) if split else [None]  # None: the shared scene
    meta = {"horizon": tasks_lib.suite_horizon(suite), "labels": {},
            "names": [t.name for t in tasks_lib.get_suite(suite)]}
    oks, phases, steps, done_tasks = [], [], [], []
    t0 = time.time()
    first_total = 0.0
    reported = set()
    cfg = env_config(image_size, layout_shift, env_sets)
    for gi, g in enumerate(groups):
        env = tasks_lib.make_suite_env(suite, cfg, coarse=collisions == "coarse", tasks=g)
        ex = expert_lib.make_expert(env, suite, tasks=g)
        ids = task_ids if g is None else list(g)
        local = {i: (i if g is None else g.index(i)) for i in ids}  # suite index -> env task index
        for i in ids:
            meta["labels"][i] = ex.labels[local[i]]
        roll = expert_lib.make_rollout(env, ex, tasks_lib.suite_horizon(suite))
        keys, tasks = episode_keys(seed, ids, seeds)  # suite-level task indices: the same keys with or without split
        local_tasks = np.asarray([local[int(i)] for i in tasks], np.int32)
        n = len(tasks)
        size = n if batch <= 0 else min(batch, n)
        first = None
        for lo in range(0, n, size):
            idx = np.arange(lo, lo + size)
            idx = np.where(idx < n, idx, 0)  # pad the last chunk with episode 0 (dropped below)
            t_chunk = time.time()
            ok, st, es = roll(jnp.asarray(keys[idx]), jnp.asarray(local_tasks[idx]))
            ok, ph, t = np.asarray(ok), np.asarray(es.phase), np.asarray(st.t)
            keep = np.arange(lo, lo + size) < n
            oks.append(ok[keep])
            phases.append(ph[keep])
            steps.append(t[keep])
            done_tasks.append(tasks[lo:lo + size][: int(keep.sum())])
            if first is None:
                first = time.time() - t_chunk
            all_tasks = np.concatenate(done_tasks)
            if lo + size < n or len(groups) > 1:  # progress: a time limit still leaves the finished tasks' rows
                print(f"   {suite}: {len(all_tasks)} episodes done, {int(sum(o.sum() for o in oks))} solved, "
                      f"{time.time() - t0:.1f} s elapsed", flush=True)
                later = groups[gi + 1:]  # split groups still to run (tuples)
                pending = np.concatenate([tasks[lo + size:]] + [np.repeat(np.asarray(h, np.int32), seeds)
                                                                 for h in later])
                res = _collected(oks, phases, steps, all_tasks, meta)
                for r in summarize(res, finished_tasks(np.concatenate([all_tasks, pending]), len(all_tasks), reported)):
                    print("   finished " + row_line(r), flush=True)
                    reported.add(r["index"])
        first_total += first
    return {**_collected(oks, phases, steps, np.concatenate(done_tasks), meta), "seconds": time.time() - t0,
            "compile_seconds": first_total}


def _collected(oks, phases, steps, tasks, meta) -> dict:
    """The outcomes so far, in the layout :func:`summarize` reads."""
    return {"ok": np.concatenate(oks), "tasks": np.asarray(tasks, np.int32), "phase": np.concatenate(phases),
            "steps": np.concatenate(steps), **meta}


def finished_tasks(tasks, done: int, reported=()) -> list:
    """Task indices (in episode order) all of whose episodes are among the first ``done`` of
    ``tasks`` (E,), leaving out those in ``reported``."""
    tasks = np.asarray(tasks)
    head, tail = tasks[:done], tasks[done:]
    return [int(i) for i in dict.fromkeys(head.tolist()) if i not in reported and not np.any(tail == i)]


def summarize(res: dict, task_ids) -> list:
    """Per-task rows: name, successes, n, rate, wilson lo/hi, median / max control steps of the solved
    episodes (how close to the horizon), failure phase histogram {label: count}."""
    rows = []
    for i in task_ids:
        m = res["tasks"] == i
        ok = res["ok"][m]
        s, n = int(ok.sum()), int(m.sum())
        lo, hi = wilson(s, n)
        fails = collections.Counter(res["labels"][i][int(p)] for p in res["phase"][m][~ok])
        t = res["steps"][m][ok]
        rows.append({"task": res["names"][i], "index": int(i), "successes": s, "n": n, "rate": s / n if n else 0.0,
                     "wilson_lo": float(lo), "wilson_hi": float(hi),
                     "steps_median": float(np.median(t)) if s else None, "steps_max": int(t.max()) if s else None,
                     "horizon": int(res["horizon"]), "failure_phases": dict(fails.most_common())})
    return rows


def print_table(suite: str, rows: list, seconds: float, compile_seconds: float) -> None:
    print(f"\n== {suite}: {sum(r['n'] for r in rows)} episodes in {seconds:.1f} s "
          f"(first chunk, compile included: {compile_seconds:.1f} s)")
    h = rows[0]["horizon"] if rows else 0
    print(f"  {'#':>2} {'task':44s} {'succ':>7} {'rate':>6}  {'wilson 95 %':14s} {'steps med/max':>13} (of {h})"
          f"  failures: final segment")
    for r in rows:
        print("  " + row_line(r))


def row_line(r: dict) -> str:
    """One task's row of the table (a row of :func:`summarize`)."""
    fails = ", ".join(f"{k} x{v}" for k, v in r["failure_phases"].items())
    st = f"{r['steps_median']:.0f}/{r['steps_max']}" if r["successes"] else "-"
    return (f"{r['index']:2d} {r['task']:44s} {r['successes']:3d}/{r['n']:<3d} {r['rate'] * 100:5.1f}%  "
            f"[{r['wilson_lo'] * 100:5.1f}, {r['wilson_hi'] * 100:5.1f}] {st:>13}         {fails}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="all", help=f"one of {list(tasks_lib.SUITE_NAMES)} or 'all'")
    ap.add_argument("--seeds", type=int, default=50, help="episodes per task")
    ap.add_argument("--tasks", default="", help="comma-separated task indices or names (default: all)")
    ap.add_argument("--image-size", type=int, default=16, help="agentview render size (16..256)")
    ap.add_argument("--batch", type=int, default=0, help="episodes per jitted call (0: a suite at once)")
    ap.add_argument("--seed", type=int, default=0, help="base PRNG seed of the episodes")
    ap.add_argument("--min-rate", type=float, default=0.95, help="exit 1 if a task's rate is below this")
    ap.add_argument("--json", default="", help="write the per-task results here")
    ap.add_argument("--collisions", choices=list(COLLISION_MODELS), default="coarse",
                    help="the scenes' collision model (EnvConfig.collisions): coarse (the default, "
                         "tasks.coarse_collisions) or full")
    ap.add_argument("--split", action=argparse.BooleanOptionalAction, default=True,
                    help="one env per tasks.task_groups group (scenes without the other groups' parked objects; "
                         "default, validated at 50 seeds on the GPU); --no-split: the shared scene")
    ap.add_argument("--layout-shift", type=float, default=0.0,
                    help="m: each episode moves the task's layout by one random offset in ±this (the fixtures stay; docs/env.md)")
    add_set_argument(ap, help="override a field of the env config (EnvConfig) after the flags: FIELD=VALUE or "
                              "SECTION.FIELD=VALUE (e.g. layout_shift=0.05), VALUE read as JSON or else a string; "
                              "repeatable")
    args = ap.parse_args(argv)
    if args.suite != "all" and args.suite not in tasks_lib.SUITE_NAMES:
        raise ValueError(f"--suite must be one of {list(tasks_lib.SUITE_NAMES)} or 'all', got {args.suite!r}")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.batch < 0:
        raise ValueError(f"--batch must be >= 0, got {args.batch}")
    if not 0.0 <= args.min_rate <= 1.0:
        raise ValueError(f"--min-rate must be in [0, 1], got {args.min_rate}")
    suites = list(tasks_lib.SUITE_NAMES) if args.suite == "all" else [args.suite]
    # ValueError for a bad flag value or --set field; a suite that cannot take a layout shift: make_suite_env's,
    # before any compile
    env_config(args.image_size, args.layout_shift, args.sets)
    selected = {s: select_tasks(s, args.tasks) for s in suites}
    if args.tasks:
        wanted = {x.strip() for x in args.tasks.split(",") if not x.strip().isdigit()}
        known = {t.name for s in suites for t in tasks_lib.get_suite(s)}
        if wanted - known:
            raise ValueError(f"unknown task names {sorted(wanted - known)} in suites {suites}; valid: {sorted(known)}")
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}; "
          f"{args.seeds} seeds per task, image {args.image_size} px, batch {args.batch or 'all'}")
    report = {"config": vars(args), "device": jax.devices()[0].device_kind, "suites": {}}
    below = []
    for s in suites:
        if not selected[s]:
            continue
        res = run_suite(s, selected[s], args.seeds, args.image_size, args.batch, args.seed, collisions=args.collisions,
                        split=args.split, layout_shift=args.layout_shift, env_sets=args.sets)
        rows = summarize(res, selected[s])
        print_table(s, rows, res["seconds"], res["compile_seconds"])
        report["suites"][s] = {"seconds": res["seconds"], "compile_seconds": res["compile_seconds"], "tasks": rows}
        below += [f"{s}/{r['task']} ({r['rate'] * 100:.1f} %)" for r in rows if r["rate"] < args.min_rate]
    report["below_min_rate"] = below
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
        print(f"wrote {args.json}")
    if below:
        print(f"\n{len(below)} task(s) below {args.min_rate * 100:.0f} %: " + ", ".join(below))
        return 1
    print(f"\nall tasks at or above {args.min_rate * 100:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
