"""Wall time of the closed-loop evaluation sweep (issue: the ``paper`` protocol in one GPU run).

Runs the evaluation protocol of ``eval_cross.py`` -- every task of every suite, ``--trials``
rollouts per task, every level -- for ONE policy, with the library's jitted rollout
(``eval.rollout.make_rollout``: one ``lax.scan`` per episode, vmapped over environments and
levels) and ``eval.sweep.run_suite``, and prints per suite: episodes, compile time, run time,
episodes/s and control steps/s.  Default: 4 suites x 10 tasks x 50 rollouts x 4 levels = 8,000
episodes.

The policy is the ``--config`` experiment preset's (``configs.get``; ``--set policy.FIELD=VALUE`` changes a
field of it, as in run_all.py) with random weights unless ``--checkpoint`` is given.
An untrained policy succeeds at nothing, so every episode runs to the suite's horizon (and
``skip_done`` never shortens a batch): the figure is the sweep's worst case.  Long runs on its
task-group scenes by default (``--split``, ``tasks.task_groups``; ``--no-split``: the shared
scene, 85 instead of 43 dofs), as eval_cross does.

    python experiments/bench_sweep.py --config small                          # GPU, 8,000 episodes
    python experiments/bench_sweep.py --config small --suites long --levels-per-call 1 \\
        --json sweep.json --resume                # the same in time-limited pieces, one row per level
    python experiments/bench_sweep.py --config tiny --suites object --trials 1 \\
        --levels clean ll_severe --max-steps 12 --batch 10                   # CPU smoke run
    python experiments/bench_sweep.py --config small --set policy.image_size=64   # another policy of the preset
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
from flax import nnx

import configs
from eventvla_jax import degrade
from eventvla_jax.eval import rollout as rollout_lib
from eventvla_jax.eval.sweep import precompile_many, run_suite
from eventvla_jax.model import EventVLAPolicy, WordTokenizer
from eventvla_jax.pipeline.jsonio import write_json_atomic
from eventvla_jax.pipeline.overrides import add_set_argument, apply_experiment_overrides
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import EnvConfig

SUITES = ("spatial", "object", "goal", "long")
OPTIONAL_SETTINGS = ("sets", "event_frames")  # settings written only when given (absent: none), compared on --resume either way


def policy_config(args):
    """The ``--config`` preset's policy with the ``--set`` items applied (ValueError for a bad one)."""
    return apply_experiment_overrides(configs.get(args.config), args.sets).policy


def _resumed_rows(path: str, settings: dict) -> list:
    """Rows of the suites finished in an earlier run writing ``path`` (none if it does not exist);
    SystemExit if that run used other settings or another device, or the file is unreadable."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        old = json.loads(p.read_text())
        rows, prev = old["rows"], old["settings"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise SystemExit(f"--resume: {path} is not a bench_sweep result file ({e}); move it away or drop --resume")
    keys = list(settings) + [k for k in OPTIONAL_SETTINGS if k not in settings]
    diff = {k: (prev.get(k), settings.get(k)) for k in keys if prev.get(k) != settings.get(k)}
    if diff:
        raise SystemExit(f"--resume: {path} was measured with other settings {diff} (earlier, now); "
                         "use another --json file")
    return rows


def _row_levels(row: dict, levels: list) -> list:
    """The levels a result row measured (rows written before level groups existed: all of them)."""
    return list(row.get("levels", levels))


def _row_tasks(row: dict):
    """The suite task indices a result row measured (None: the whole suite in its shared scene)."""
    return tuple(row["tasks"]) if row.get("tasks") is not None else None


def _label(row: dict, levels: list) -> str:
    lv = _row_levels(row, levels)
    tk = _row_tasks(row)
    out = row["suite"] + (f" tasks {','.join(map(str, tk))}" if tk is not None else "")
    return out if lv == list(levels) else f"{out} ({', '.join(lv)})"


def _todo_units(suites: list, levels: list, per_call: int, done_rows: list, groups=None) -> dict:
    """``{(suite, task group): [level group, ...]}`` still to run, in order: each (suite, task
    group)'s levels not in ``done_rows``, in groups of ``per_call`` (every level group of a unit
    has the same size, so one executable serves them).  groups: ``{suite: [task index tuple,
    ...]}`` for a split sweep (default: one group None per suite, the shared scene).  SystemExit
    if the levels left cannot be split so."""
    units = {}
    for suite in suites:
        for g in (groups or {}).get(suite, [None]):
            g = tuple(g) if g is not None else None
            done = {lv for r in done_rows if r["suite"] == suite and _row_tasks(r) == g
                    for lv in _row_levels(r, levels)}
            left = [lv for lv in levels if lv not in done]
            if len(left) % per_call:
                raise SystemExit(f"{_label({'suite': suite, 'tasks': g}, levels)}: {len(left)} level(s) left to run ({', '.join(left)}) cannot be split "
                                 f"into calls of --levels-per-call {per_call}")
            units[(suite, g)] = [left[i:i + per_call] for i in range(0, len(left), per_call)]
    return units


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="small",
                    help=f"experiment preset whose policy runs with random weights, one of {list(configs.names())}")
    ap.add_argument("--checkpoint", default=None, help="evaluate this checkpoint instead of random weights")
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--levels", nargs="+", default=list(degrade.LEVEL_NAMES))
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--batch", type=int, default=None, help="envs per call per level (default: a whole suite)")
    ap.add_argument("--max-steps", type=int, default=None, help="control steps per episode (default: the horizon)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--event-frames", default="render", choices=["render", "interp"],
                    help="the DVS sub-frames: each rendered (default) or interpolated from one render per control "
                         "step (EnvConfig.event_frames, docs/env.md)")
    ap.add_argument("--collisions", default="coarse", choices=["coarse", "full"],
                    help="the suites' collision model (EnvConfig.collisions): coarse (the default, "
                         "tasks.coarse_collisions) or full")
    ap.add_argument("--split", action=argparse.BooleanOptionalAction, default=True,
                    help="one env per tasks.task_groups group: scenes without the other groups' parked objects "
                         "(cheaper physics; same episode starts; default); --no-split: every suite in its shared scene")
    ap.add_argument("--compile-threads", type=int, default=4,
                    help="suites compiled concurrently before any runs (1: one after another)")
    ap.add_argument("--levels-per-call", type=int, default=None,
                    help="levels vmapped in one call (default: all); a suite then runs as several calls, "
                         "each its own row, so a time-limited job can resume between them")
    ap.add_argument("--compile-cache", default=None,
                    help="JAX persistent compilation cache directory (a rerun of the same shapes skips the compile)")
    ap.add_argument("--json", default=None, help="results, rewritten after every suite (or level group)")
    ap.add_argument("--resume", action="store_true",
                    help="keep the suites / levels already in --json (same settings and device) and run only the others")
    add_set_argument(ap, help="override a field of the --config preset's policy (not with --checkpoint): "
                              "policy.FIELD=VALUE, VALUE read as JSON or else a string; repeatable")
    a = ap.parse_args(argv)
    # ------------------------------------------------------------ validation before anything runs
    rollout_lib.check_suites(a.suites)
    for lv in a.levels:
        degrade.get_level(lv)
    if a.trials < 1 or (a.batch is not None and a.batch < 1) or a.compile_threads < 1:
        raise SystemExit("--trials, --batch and --compile-threads must be >= 1")
    if a.resume and not a.json:
        raise SystemExit("--resume needs --json (the file whose finished suites are kept)")
    if len(set(a.levels)) != len(a.levels):
        raise SystemExit(f"--levels names a level twice: {a.levels}")
    if a.checkpoint and a.sets:
        raise SystemExit("--set changes the --config preset's policy; with --checkpoint the policy is the checkpoint's")
    try:
        cfg = None if a.checkpoint else policy_config(a)
    except ValueError as e:
        raise SystemExit(f"--config / --set: {e}")
    per_call = len(a.levels) if a.levels_per_call is None else a.levels_per_call
    if not 1 <= per_call <= len(a.levels):
        raise SystemExit(f"--levels-per-call must be in [1, {len(a.levels)}] (the number of --levels), got {per_call}")
    if a.compile_cache:
        jax.config.update("jax_compilation_cache_dir", a.compile_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    dev = jax.devices()[0].device_kind
    settings = {"device": dev, "jax": jax.__version__, "config": None if a.checkpoint else a.config,
                "checkpoint": a.checkpoint, "levels": list(a.levels), "trials": a.trials, "batch": a.batch,
                "max_steps": a.max_steps, "seed": a.seed, "collisions": a.collisions, "split": a.split}
    if a.sets:
        settings["sets"] = list(a.sets)
    if a.event_frames != "render":  # absent at the default: earlier result files still resume
        settings["event_frames"] = a.event_frames
    done_rows = _resumed_rows(a.json, settings) if a.resume else []
    groups = {s: tasks_lib.scene_groups(s) for s in a.suites} if a.split else None
    units = _todo_units(a.suites, a.levels, per_call, done_rows, groups)
    if a.checkpoint:
        model, side = rollout_lib.load_policy(a.checkpoint)
        tok_json = (side.get("meta") or {}).get("tokenizer")
    else:
        model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
        tok_json = None
    pcfg = model.cfg
    graphdef, params = nnx.split(model)
    env_cfg = EnvConfig(image_size=pcfg.image_size, history=pcfg.history_len, render_wrist=pcfg.use_wrist,
                        events=pcfg.has_events, event_camera=pcfg.event_camera, event_frames=a.event_frames,
                        collisions=a.collisions)
    rows, t_all, jobs = list(done_rows), time.perf_counter(), []
    todo = [u for u in units if units[u]]
    if done_rows:
        print(f"  resumed from {a.json}: " + ", ".join(_label(r, a.levels) for r in done_rows) + " already measured",
              flush=True)
    for suite, group in todo:
        env = rollout_lib.suite_env(suite, env_cfg, tasks=group)
        # the suite's vocabulary either way (a split sweep's envs hold a few of its instructions)
        tok = WordTokenizer.from_json(tok_json) if tok_json else WordTokenizer.from_instructions(
            sorted(t.instruction for t in tasks_lib.get_suite(suite)))
        ro = rollout_lib.make_rollout(env, model, rollout_lib.RolloutConfig(max_steps=a.max_steps), tokenizer=tok)
        jobs.append((ro, params, units[(suite, group)][0], a.batch or env.num_tasks * a.trials))
    # compile every suite ahead of time for the sweep's exact shapes (concurrently), then time
    # each suite's whole run (no warm-up episode: a padded warm-up batch would run a whole
    # suite-sized batch to the horizon again)
    compile_each, compile_wall = precompile_many(jobs, threads=a.compile_threads)
    call = 1 + max((r.get("call", 0) for r in done_rows), default=0)
    if jobs:
        print(f"  compiled {len(jobs)} env(s) in {compile_wall:.1f} s wall ({a.compile_threads} thread(s))",
              flush=True)
        for (s, g), c in zip(todo, compile_each):
            print(f"    {_label({'suite': s, 'tasks': g}, a.levels)}: {c.describe()}", flush=True)
    for (suite, tgroup), (ro, _, _, batch), ct in zip(todo, jobs, compile_each):
        compile_s, phases = ct.total, {"trace_s": ct.trace_s, "lower_s": ct.lower_s, "xla_s": ct.xla_s,
                                       "cache_hit": ct.cache_hit}
        n_ep = ro.env.num_tasks * a.trials
        for group in units[(suite, tgroup)]:
            t0 = time.perf_counter()
            counts = run_suite(ro, params, group, trials=a.trials, seed=a.seed, batch_envs=batch, name=suite,
                               key_ids=tgroup)
            run_s = time.perf_counter() - t0
            episodes = n_ep * len(group)
            steps = float((counts.mean_steps * counts.trials).sum())
            rows.append({"suite": suite, "tasks": list(tgroup) if tgroup is not None else None,
                         "levels": list(group), "episodes": episodes,
                         "envs_per_call": batch * len(group), "compile_s": compile_s, **phases, "run_s": run_s,
                         "episodes_s": episodes / run_s, "control_steps_s": steps / run_s,
                         "successes": int(counts.successes.sum()), "compile_wall_s": compile_wall,
                         "compile_threads": a.compile_threads, "call": call})
            compile_s, phases = 0.0, {}  # the suite's later level groups reuse its executable
            if a.json:  # after every suite / level group, so a time limit keeps what finished
                write_json_atomic(a.json, {"settings": settings, "rows": rows})
            print(f"  {_label(rows[-1], a.levels)}: {episodes} episodes in {run_s:.1f} s, "
                  f"{episodes / run_s:,.1f} episodes/s, {steps / run_s:,.0f} control steps/s", flush=True)
    total = time.perf_counter() - t_all
    print(f"\n## Evaluation sweep — {dev}, jax {jax.__version__}, policy {pcfg.image_size}px "
          f"{'checkpoint ' + a.checkpoint if a.checkpoint else a.config + ' (random weights)'}"
          + "".join(f" --set {x}" for x in a.sets) + "\n")
    print("| suite | episodes | envs / call | compile (s) | run (s) | episodes / s | control steps / s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {_label(r, a.levels)} | {r['episodes']:,} | {r['envs_per_call']:,} | {r['compile_s']:.1f} | {r['run_s']:.1f} | "
              f"{r['episodes_s']:,.1f} | {r['control_steps_s']:,.0f} |")
    eps = sum(r["episodes"] for r in rows)
    run = sum(r["run_s"] for r in rows)
    compile_walls = {r.get("call", 0): r["compile_wall_s"] for r in rows}  # one concurrent compile per invocation
    print(f"| **all** | {eps:,} | | {sum(compile_walls.values()):.1f} (wall) | {run:.1f} | {eps / run:,.1f} | |")
    print(f"\nwall time of this invocation (compiles included): {total:.1f} s"
          + (f"; {len(done_rows)} suite(s) taken from an earlier run" if done_rows else ""))
    out = {"settings": settings, "rows": rows, "wall_s": total}
    if a.json:
        write_json_atomic(a.json, out)
    return out


if __name__ == "__main__":
    main()
