"""Wall time of the closed-loop evaluation sweep (issue: the ``paper`` protocol in one GPU run).

Runs the evaluation protocol of ``eval_cross.py`` -- every task of every suite, ``--trials``
rollouts per task, every level -- for ONE policy, with the library's jitted rollout
(``eval.rollout.make_rollout``: one ``lax.scan`` per episode, vmapped over environments and
levels) and ``eval.sweep.run_suite``, and prints per suite: episodes, compile time, run time,
episodes/s and control steps/s.  Default: 4 suites x 10 tasks x 50 rollouts x 4 levels = 8,000
episodes.

The policy is the ``--config`` size with random weights unless ``--checkpoint`` is given.
An untrained policy succeeds at nothing, so every episode runs to the suite's horizon (and
``skip_done`` never shortens a batch): the figure is the sweep's worst case.

    python experiments/bench_sweep.py --config small                          # GPU, 8,000 episodes
    python experiments/bench_sweep.py --config tiny --suites object --trials 1 \\
        --levels clean ll_severe --max-steps 12 --batch 10                   # CPU smoke run
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from flax import nnx  # noqa: E402

from eventvla_jax import degrade  # noqa: E402
from eventvla_jax.eval import rollout as rollout_lib  # noqa: E402
from eventvla_jax.eval.sweep import precompile_many, run_suite  # noqa: E402
from eventvla_jax.model import EventVLAPolicy, WordTokenizer, get_config  # noqa: E402
from eventvla_jax.sim.env import EnvConfig  # noqa: E402
from run_all import write_json_atomic  # noqa: E402

SUITES = ("spatial", "object", "goal", "long")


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
    diff = {k: (prev.get(k), v) for k, v in settings.items() if prev.get(k) != v}
    if diff:
        raise SystemExit(f"--resume: {path} was measured with other settings {diff} (earlier, now); "
                         "use another --json file")
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="small", help="policy size (tiny / small / base) for random weights")
    ap.add_argument("--checkpoint", default=None, help="evaluate this checkpoint instead of random weights")
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--levels", nargs="+", default=list(degrade.LEVEL_NAMES))
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--batch", type=int, default=None, help="envs per call per level (default: a whole suite)")
    ap.add_argument("--max-steps", type=int, default=None, help="control steps per episode (default: the horizon)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--coarse", action="store_true", help="the suites' opt-in coarse collision model")
    ap.add_argument("--compile-threads", type=int, default=4,
                    help="suites compiled concurrently before any runs (1: one after another)")
    ap.add_argument("--json", default=None, help="results, rewritten after every suite")
    ap.add_argument("--resume", action="store_true",
                    help="keep the suites already in --json (same settings and device) and run only the others")
    a = ap.parse_args(argv)
    # ------------------------------------------------------------ validation before anything runs
    rollout_lib.check_suites(a.suites)
    for lv in a.levels:
        degrade.get_level(lv)
    if a.trials < 1 or (a.batch is not None and a.batch < 1) or a.compile_threads < 1:
        raise SystemExit("--trials, --batch and --compile-threads must be >= 1")
    if a.resume and not a.json:
        raise SystemExit("--resume needs --json (the file whose finished suites are kept)")
    dev = jax.devices()[0].device_kind
    settings = {"device": dev, "config": None if a.checkpoint else a.config, "checkpoint": a.checkpoint,
                "levels": list(a.levels), "trials": a.trials, "batch": a.batch, "max_steps": a.max_steps,
                "seed": a.seed, "coarse": a.coarse}
    done_rows = _resumed_rows(a.json, settings) if a.resume else []
    if a.checkpoint:
        model, side = rollout_lib.load_policy(a.checkpoint)
        tok_json = (side.get("meta") or {}).get("tokenizer")
    else:
        cfg = get_config(a.config)
        model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
        tok_json = None
    pcfg = model.cfg
    graphdef, params = nnx.split(model)
    env_cfg = EnvConfig(image_size=pcfg.image_size, history=pcfg.history_len, render_wrist=pcfg.use_wrist,
                        events=pcfg.has_events)
    rows, t_all, jobs = list(done_rows), time.perf_counter(), []
    todo = [s for s in a.suites if s not in {r["suite"] for r in done_rows}]
    if done_rows:
        print(f"  resumed from {a.json}: " + ", ".join(r["suite"] for r in done_rows) + " already measured", flush=True)
    for suite in todo:
        env = rollout_lib.suite_env(suite, env_cfg, coarse=a.coarse)
        tok = WordTokenizer.from_json(tok_json) if tok_json else WordTokenizer.from_instructions(
            sorted(t.instruction for t in env.tasks))
        ro = rollout_lib.make_rollout(env, model, rollout_lib.RolloutConfig(max_steps=a.max_steps), tokenizer=tok)
        jobs.append((ro, params, a.levels, a.batch or env.num_tasks * a.trials))
    # compile every suite ahead of time for the sweep's exact shapes (concurrently), then time
    # each suite's whole run (no warm-up episode: a padded warm-up batch would run a whole
    # suite-sized batch to the horizon again)
    compile_each, compile_wall = precompile_many(jobs, threads=a.compile_threads)
    call = 1 + max((r.get("call", 0) for r in done_rows), default=0)
    if jobs:
        print(f"  compiled {len(jobs)} suite(s) in {compile_wall:.1f} s wall ({a.compile_threads} thread(s); "
              + ", ".join(f"{s} {c:.1f} s" for s, c in zip(todo, compile_each)) + ")", flush=True)
    for suite, (ro, _, _, batch), compile_s in zip(todo, jobs, compile_each):
        n_ep = ro.env.num_tasks * a.trials
        t0 = time.perf_counter()
        counts = run_suite(ro, params, a.levels, trials=a.trials, seed=a.seed, batch_envs=batch, name=suite)
        run_s = time.perf_counter() - t0
        episodes = n_ep * len(a.levels)
        steps = float((counts.mean_steps * counts.trials).sum())
        rows.append({"suite": suite, "episodes": episodes, "envs_per_call": batch * len(a.levels),
                     "compile_s": compile_s, "run_s": run_s, "episodes_s": episodes / run_s,
                     "control_steps_s": steps / run_s, "successes": int(counts.successes.sum()),
                     "compile_wall_s": compile_wall, "compile_threads": a.compile_threads, "call": call})
        if a.json:  # after every suite, so a time limit keeps what finished
            write_json_atomic(a.json, {"settings": settings, "rows": rows})
        print(f"  {suite}: {episodes} episodes in {run_s:.1f} s, "
              f"{episodes / run_s:,.1f} episodes/s, {steps / run_s:,.0f} control steps/s", flush=True)
    total = time.perf_counter() - t_all
    print(f"\n## Evaluation sweep — {dev}, jax {jax.__version__}, policy {pcfg.image_size}px "
          f"{'checkpoint ' + a.checkpoint if a.checkpoint else a.config + ' (random weights)'}\n")
    print("| suite | episodes | envs / call | compile (s) | run (s) | episodes / s | control steps / s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['suite']} | {r['episodes']:,} | {r['envs_per_call']:,} | {r['compile_s']:.1f} | {r['run_s']:.1f} | "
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
