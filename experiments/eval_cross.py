"""LIBERO-Cross evaluation: every task of every suite, N trials per task, under each level, for each method.

    python experiments/eval_cross.py --run tiny \\
        --method "Ours=runs/tiny/train_eventvla" --method "Ours w/o event=runs/tiny/train_eventvla:no_events" \\
        --method "RGB only=runs/tiny/pretrain_rgb" [--suites spatial object goal long] \\
        [--levels clean ll_mild ll_dark ll_severe] [--trials 50] [--seed 0] [--batch 50] [--max-steps N] [--videos]
        [--event-source runs/tiny/rgb2event[:learned_prei|:learned_ts]] [--layout-shift 0.05] [--event-fps 100]
        [--event-frames render|interp] [--collisions coarse|full]

Writes ``<out>/<run>/results.md``, ``results.json``, ``success_vs_level.png`` (and, with ``--videos``,
one GIF per method x suite x level).  The command line of :func:`eventvla_jax.eval.cross.evaluate`;
that module's docstring describes the methods, the learned event camera (``--event-source``), the
tokenizer and what is checked before anything runs.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Callable, Optional

from eventvla_jax import degrade
from eventvla_jax.eval import report, rollout
from eventvla_jax.eval.cross import DEFAULT_SUITES, evaluate, parse_event_source, parse_method
from eventvla_jax.events.source import EVENT_FRAME_MODES
from eventvla_jax.pipeline import compile_cache
from eventvla_jax.sim.env import COLLISION_MODELS, EnvConfig


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="name of the results folder under --out")
    ap.add_argument("--method", action="append", required=True, help="NAME=DIR[:no_events|:no_images] (repeatable; :no_images zeroes its RGB, an event policy only)")
    ap.add_argument("--suites", nargs="+", default=list(DEFAULT_SUITES))
    ap.add_argument("--tasks", nargs="+", default=None, help="task names (default: every task of each suite)")
    ap.add_argument("--levels", nargs="+", default=list(degrade.LEVEL_NAMES))
    ap.add_argument("--trials", type=int, default=50, help="rollouts per task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=50, help="envs per compiled batch (per level)")
    ap.add_argument("--replan", type=int, default=None, help="replan every N steps (default: chunk length K)")
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument("--max-steps", type=int, default=None,
                    help="control steps per episode incl. the wait steps (default: the suite horizon)")
    ap.add_argument("--videos", action="store_true", help="write a GIF per method x suite x level")
    ap.add_argument("--video-every", type=int, default=2)
    ap.add_argument("--event-source", default=None, metavar="PATH[:KIND]",
                    help="event camera of every event method: the frozen RGB-to-event simulator of this "
                         "train_rgb2event.py run (run dir or its checkpoints) instead of the DVS emulator; KIND "
                         "(learned_prei | learned_ts) pins the head, default: the one of each policy's event_repr")
    ap.add_argument("--split", action=argparse.BooleanOptionalAction, default=None,
                    help="one env per sim.tasks.task_groups group (scenes without the other groups' parked objects: "
                         "cheaper physics, same episode starts; results within the solver's tolerance of the shared "
                         "scene). Default: on (off with a test env_factory); --no-split: every suite in its shared scene")
    ap.add_argument("--layout-shift", type=float, default=0.0, metavar="M",
                    help="EnvConfig.layout_shift: each episode moves its task's layout by up to +-M metres "
                         "(object suite; 0 = the fixed layouts; a run_all run's run.layout_shift)")
    ap.add_argument("--event-fps", type=float, default=EnvConfig.event_fps,
                    help="the DVS emulator's frame rate in Hz (EnvConfig.event_fps; a whole number of frames per "
                         "control step)")
    ap.add_argument("--event-frames", choices=list(EVENT_FRAME_MODES), default="render",
                    help="EnvConfig.event_frames: render every DVS sub-frame, or interpolate them in log intensity "
                         "from one render per control step (docs/env.md)")
    ap.add_argument("--collisions", choices=list(COLLISION_MODELS), default="coarse",
                    help="EnvConfig.collisions: the suite scenes' collision model, coarse (the default, "
                         "sim.tasks.coarse_collisions) or full")
    ap.add_argument("--fresh", action="store_true",
                    help="run every unit again, even one an interrupted earlier run into the same folder finished")
    ap.add_argument("--out", default="results")
    ap.add_argument("--quiet", action="store_true")
    compile_cache.add_argument(ap)
    return ap


def main(argv=None, env_factory: Optional[Callable] = None) -> dict:
    """Run the evaluation; returns the written paths. ``env_factory(suite, EnvConfig) -> Env``
    replaces the suite registry (tests use a tiny env)."""
    a = build_parser().parse_args(argv)
    for lv in a.levels:  # the level names first (cheapest, and before any method is parsed)
        degrade.get_level(lv)
    if env_factory is None:
        rollout.check_suites(a.suites)
    methods = [parse_method(m) for m in a.method]
    compile_cache.enable(a.compile_cache)
    paths = evaluate(methods, out_dir=os.path.join(a.out, a.run), suites=a.suites, levels=a.levels, trials=a.trials,
                     seed=a.seed, batch=a.batch, tasks=a.tasks, replan=a.replan, wait_steps=a.wait_steps,
                     max_steps=a.max_steps, videos=a.videos, video_every=a.video_every, env_factory=env_factory,
                     progress=None if a.quiet else sys.stderr, extra_meta={"argv": list(argv or sys.argv[1:])},
                     event_source=None if a.event_source is None else parse_event_source(a.event_source),
                     split=a.split, resume=not a.fresh, layout_shift=a.layout_shift, event_fps=a.event_fps,
                     event_frames=a.event_frames, collisions=a.collisions)
    if not a.quiet:
        print(report.markdown_table(paths["counts"], a.levels, a.suites))
        print(f"wrote {paths['markdown']}, {paths['json']}" + (f", {paths['plot']}" if paths["plot"] else ""))
    return paths


if __name__ == "__main__":
    main()
