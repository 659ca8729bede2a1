"""LIBERO-Cross evaluation: every task of every suite, N trials per task, under each level, for each method.

    python experiments/eval_cross.py --run tiny \\
        --method "Ours=runs/tiny/train_eventvla" --method "Ours w/o event=runs/tiny/train_eventvla:no_events" \\
        --method "RGB only=runs/tiny/pretrain_rgb" [--suites spatial object goal long] \\
        [--levels clean ll_mild ll_dark ll_severe] [--trials 50] [--seed 0] [--batch 50] [--videos]

A method is ``NAME=DIR`` (a run dir holding ``checkpoints/`` or the checkpoints dir itself;
latest step), ``:no_events`` runs it with the event pathway off.  Everything is validated
(names, checkpoints, policy / env compatibility) before any rollout runs.  Writes
``<out>/<run>/results.md``, ``results.json`` (Wilson 95 % intervals, seeds, checkpoints),
``success_vs_level.png`` and, with ``--videos``, ``videos/<method>_<suite>_<level>.gif``
(RGB | degraded RGB | PREI of the first episode).  Episodes depend only on (seed, task, trial):
the same checkpoints and seed reproduce the results exactly.

Tokenizer: the checkpoint's ``meta.tokenizer`` if saved, else a word vocabulary built from the
instructions of all evaluated suites (recorded in results.json).
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from typing import Callable, Optional

from eventvla_jax import degrade
from eventvla_jax.eval import report, rollout, sweep
from eventvla_jax.model import WordTokenizer
from eventvla_jax.sim.env import EnvConfig

DEFAULT_SUITES = ("spatial", "object", "goal", "long")


def parse_method(spec: str) -> tuple[str, str, bool]:
    """``NAME=DIR[:no_events]`` -> (name, dir, use_events)."""
    if "=" not in spec:
        raise ValueError(f"--method must be NAME=DIR[:no_events], got {spec!r}")
    name, path = spec.split("=", 1)
    use_events = True
    if path.endswith(":no_events"):
        path, use_events = path[: -len(":no_events")], False
    if not name.strip() or not path:
        raise ValueError(f"--method must be NAME=DIR[:no_events], got {spec!r}")
    return name.strip(), path, use_events


def _ckpt_dir(path: str) -> str:
    sub = os.path.join(path, "checkpoints")
    return sub if os.path.isdir(sub) else path


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_") or "x"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="name of the results folder under --out")
    ap.add_argument("--method", action="append", required=True, help="NAME=DIR[:no_events] (repeatable)")
    ap.add_argument("--suites", nargs="+", default=list(DEFAULT_SUITES))
    ap.add_argument("--tasks", nargs="+", default=None, help="task names (default: every task of each suite)")
    ap.add_argument("--levels", nargs="+", default=list(degrade.LEVEL_NAMES))
    ap.add_argument("--trials", type=int, default=50, help="rollouts per task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=50, help="envs per compiled batch (per level)")
    ap.add_argument("--replan", type=int, default=None, help="replan every N steps (default: chunk length K)")
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument("--videos", action="store_true", help="write a GIF per method x suite x level")
    ap.add_argument("--video-every", type=int, default=2)
    ap.add_argument("--out", default="results")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv=None, env_factory: Optional[Callable] = None) -> dict:
    """Run the evaluation; returns the written paths. ``env_factory(suite, EnvConfig) -> Env``
    replaces the suite registry (tests use a tiny env)."""
    a = build_parser().parse_args(argv)
    # ---------------------------------------------------------------- validation, nothing runs yet
    for lv in a.levels:
        degrade.get_level(lv)
    if env_factory is None:
        rollout.check_suites(a.suites)
        env_factory = rollout.suite_env
    for name, v, lo in (("--trials", a.trials, 1), ("--batch", a.batch, 1), ("--wait-steps", a.wait_steps, 0),
                        ("--video-every", a.video_every, 1)):
        if v < lo:
            raise ValueError(f"{name} must be >= {lo}, got {v}")
    methods = [parse_method(m) for m in a.method]
    names = [m[0] for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique, got {names}")
    policies = {}
    for name, path, use_events in methods:
        model, side = rollout.load_policy(_ckpt_dir(path))  # missing / unreadable -> CheckpointError
        policies[name] = (model, side, use_events, _ckpt_dir(path))
    def env_cfg(model, use_events):
        pc = model.cfg
        return EnvConfig(image_size=pc.image_size, history=pc.history_len, render_wrist=pc.use_wrist,
                         events=bool(use_events and pc.has_events))

    envs = {}
    for suite in a.suites:
        for model, _, use_events, _ in policies.values():
            ecfg = env_cfg(model, use_events)
            if (suite, ecfg) not in envs:
                envs[(suite, ecfg)] = env_factory(suite, ecfg)
    # one default vocabulary over every evaluated suite (sorted: independent of the order)
    default_tok = WordTokenizer.from_instructions(sorted({t.instruction for e in envs.values() for t in e.tasks}))
    used_default = False
    compiled, rollouts = {}, {}
    cfg_rollout = dict(replan=a.replan, wait_steps=a.wait_steps, video_every=a.video_every if a.videos else 0)
    for suite in a.suites:
        for name, (model, side, use_events, _) in policies.items():
            ecfg = env_cfg(model, use_events)
            env = envs[(suite, ecfg)]
            task_idx = rollout.task_indices(env, a.tasks)  # unknown task names -> ValueError
            tok_json = (side.get("meta") or {}).get("tokenizer")
            tok = WordTokenizer.from_json(tok_json) if tok_json else default_tok
            used_default |= not tok_json
            key = (suite, ecfg, model.cfg, use_events, tok.to_json())
            if key not in compiled:  # methods of one config share one compiled rollout
                rc = rollout.RolloutConfig(use_events=use_events, **cfg_rollout)
                compiled[key] = rollout.make_rollout(env, model, rc, tokenizer=tok)  # compat errors here
            rollouts[(suite, name)] = (compiled[key], task_idx)
    # ---------------------------------------------------------------- run
    from flax import nnx

    out_dir = os.path.join(a.out, a.run)
    counts = {name: {lv: {} for lv in a.levels} for name in names}
    videos = []
    for suite in a.suites:
        for name in names:
            ro, task_idx = rollouts[(suite, name)]
            model = policies[name][0]
            res = sweep.run_suite(ro, nnx.state(model), a.levels, trials=a.trials, seed=a.seed, batch_envs=a.batch,
                                  tasks=task_idx, name=f"{name} / {suite}", progress=None if a.quiet else sys.stderr)
            for lv, cell in res.totals().items():
                counts[name][lv][suite] = cell
            if a.videos and res.frames is not None:
                os.makedirs(os.path.join(out_dir, "videos"), exist_ok=True)
                for i, lv in enumerate(a.levels):
                    fr = {k: res.frames[k][i] for k in ("rgb", "degraded", "events")}
                    p = os.path.join(out_dir, "videos", f"{_slug(name)}_{suite}_{lv}.gif")
                    videos.append(report.write_gif(p, fr, fps=20.0 / a.video_every))
    meta = {
        "seed": a.seed, "trials_per_task": a.trials, "batch": a.batch, "suites": a.suites, "levels": a.levels,
        "tasks": a.tasks, "replan": a.replan, "wait_steps": a.wait_steps, "argv": list(argv or sys.argv[1:]),
        "methods": {n: {"checkpoint": d, "step": int(side["step"]), "use_events": ue,
                        "policy_config": m.cfg.to_dict(), "tokenizer_from_checkpoint": bool(
                            (side.get("meta") or {}).get("tokenizer"))}
                    for n, (m, side, ue, d) in policies.items()},
    }
    if used_default:
        meta["default_tokenizer"] = default_tok.to_json()
    paths = report.write_report(out_dir, counts, a.levels, a.suites, meta=meta)
    paths["videos"] = videos
    if not a.quiet:
        print(report.markdown_table(counts, a.levels, a.suites))
        print(f"wrote {paths['markdown']}, {paths['json']}" + (f", {paths['plot']}" if paths["plot"] else ""))
    return paths


if __name__ == "__main__":
    main()
