"""Train the RGB-to-event simulator (App. C): U-Net f_prei and f_ts on emulator pseudo-events.

    python experiments/train_rgb2event.py --config tiny [--run-dir runs/tiny/rgb2event] [--resume] [--steps N]
        [--source synthetic|env] [--suites object ...] [--tasks NAME ...] [--video-policy expert|random|mixed]
        [--video-seed 0] [--start-steps LO HI] [--env-batch N]

Configs: ``configs/_rgb2event.py`` (tiny / small / base).  Trains on the training
trajectories only (the held-out ones are for ``eval_rgb2event.py``).  Video sources
(``--source``):

* ``synthetic`` (default): the :mod:`eventvla_jax.synthetic` scenes
  (:func:`eventvla_jax.rgb2event.synthetic_source`).
* ``env``: episodes of the MJX benchmark rendered at the DVS rate
  (:func:`eventvla_jax.rgb2event.env_source`: clean agentview of the suite env, the scripted expert,
  random actions or both, trajectory ``i`` of suite ``i % n_suites`` when several are given),
  at the config's image size and control rate.  Defaults per config (:data:`ENV_DEFAULTS`):
  ``tiny`` -- CPU-fast: the object suite's two tasks of the tiny run, expert episodes whose
  window starts at control step 10..40; ``small`` / ``base`` -- every task of the four suites,
  windows starting at 10..150.  All trajectories are simulated up front in batches of
  ``--env-batch`` (one compiled program), then rendered and emulated one by one.

The run dir gets ``video_source.json`` (the source and its settings); ``--resume`` refuses a run
dir trained on another source.  Everything (config, source names, checkpoints of the run dir) is
checked before any episode is simulated.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Callable, Optional, Sequence

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from configs import _rgb2event as registry  # noqa: E402
from eventvla_jax.rgb2event import train_rgb2event  # noqa: E402

SOURCES = ("synthetic", "env")
VIDEO_POLICIES = ("expert", "random", "mixed")
SOURCE_FILE = "video_source.json"
TINY_TASKS = ("pick_alphabet_soup_place_basket", "pick_cream_cheese_place_basket")
ENV_DEFAULTS = {  # config -> defaults of the env source (suites, tasks or None = all, policy, start range)
    "tiny": {"suites": ("object",), "tasks": TINY_TASKS, "policy": "expert", "start_steps": (10, 40)},
    "default": {"suites": ("spatial", "object", "goal", "long"), "tasks": None, "policy": "expert",
                "start_steps": (10, 150)},
}


def default_dir(config: str) -> str:
    return os.path.join(ROOT, "runs", config, "rgb2event")


def parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", default="tiny", help=f"named simulator config, one of {list(registry.names())}")
    ap.add_argument("--run-dir", default=None, help="output directory (default: runs/<config>/rgb2event)")
    return ap


def add_source_args(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The video-source switches (``--source`` and the env source's settings; defaults: :data:`ENV_DEFAULTS`)."""
    ap.add_argument("--source", default="synthetic", choices=SOURCES,
                    help="video source: synthetic scenes (default) or env-rendered benchmark episodes")
    ap.add_argument("--suites", nargs="+", default=None,
                    help="env source: benchmark suites (default: tiny -> object, else all four)")
    ap.add_argument("--tasks", nargs="+", default=None,
                    help="env source: task names of the (single) suite (default: tiny -> 2 object tasks, else all)")
    ap.add_argument("--video-policy", default=None, choices=VIDEO_POLICIES,
                    help="env source: who acts in the episodes (default expert)")
    ap.add_argument("--video-seed", type=int, default=0, help="env source: seed of the episodes (suite k: seed + k)")
    ap.add_argument("--start-steps", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                    help="env source: range of the window's first control step (default: tiny 10 40, else 10 150)")
    ap.add_argument("--env-batch", type=int, default=None,
                    help="env source: episodes simulated per compiled batch (default: min(8, trajectories))")
    return ap


class MultiSuiteSource:
    """Video source over several suites' sources: trajectory ``i`` is trajectory ``i // n`` of source ``i % n``."""

    def __init__(self, sources: Sequence):
        if not sources:
            raise ValueError("MultiSuiteSource needs at least one source")
        self.sources = list(sources)

    def prefetch(self, ids) -> None:
        n = len(self.sources)
        for k, src in enumerate(self.sources):
            mine = [int(i) // n for i in ids if int(i) % n == k]
            if mine:
                src.prefetch(mine)

    def __call__(self, traj_id, ts_s):
        n = len(self.sources)
        return self.sources[int(traj_id) % n](int(traj_id) // n, ts_s)


def env_settings(a: argparse.Namespace, cfg, check_registry: bool = True) -> dict:
    """The env source's settings from the parsed switches and :data:`ENV_DEFAULTS` (validated: ValueError;
    suite and task names against the suite registry unless ``check_registry`` is False)."""
    d = ENV_DEFAULTS.get(a.config, ENV_DEFAULTS["default"])
    suites = tuple(a.suites) if a.suites else d["suites"]
    if len(set(suites)) != len(suites):
        raise ValueError(f"--suites has duplicates: {list(suites)}")
    tasks = tuple(a.tasks) if a.tasks else (d["tasks"] if a.suites is None else None)
    if a.tasks and len(suites) != 1:
        raise ValueError(f"--tasks names tasks of one suite; got {len(suites)} suites {list(suites)}")
    start = tuple(a.start_steps) if a.start_steps else d["start_steps"]
    if start[0] < 0 or start[1] < start[0]:
        raise ValueError(f"--start-steps must be 0 <= LO <= HI, got {list(start)}")
    n_traj = cfg.data.n_train + cfg.data.n_heldout
    batch = min(8, n_traj) if a.env_batch is None else a.env_batch
    if batch < 1:
        raise ValueError(f"--env-batch must be >= 1, got {batch}")
    from eventvla_jax.sim import tasks as tasks_lib

    for s in suites if check_registry else ():
        names = [t.name for t in tasks_lib.get_suite(s)]  # unknown suite -> ValueError listing the suites
        bad = [t for t in tasks or () if t not in names]
        if bad:
            raise ValueError(f"unknown tasks {bad} for suite {s!r}; valid: {names}")
    return {"source": "env", "suites": list(suites), "tasks": None if tasks is None else list(tasks),
            "policy": a.video_policy or d["policy"], "seed": int(a.video_seed), "start_steps": list(start),
            "batch": int(batch), "image_size": cfg.data.height, "steps": cfg.data.steps,
            "control_hz": cfg.data.control_hz}


def make_env_source(settings: dict, cfg, env_factory: Optional[Callable] = None):
    """The env video source of ``settings`` (:func:`env_settings`) for the simulator config ``cfg``.

    ``env_factory(suite, EnvConfig) -> Env`` replaces the suite registry (tests use a tiny env); the
    expert then comes from ``sim.expert.make_expert(env, suite)`` (policies 'expert' / 'mixed')."""
    from eventvla_jax.rgb2event import env_source, env_video_source

    dc = cfg.data
    if dc.height != dc.width:
        raise ValueError(f"the env renders square frames; the simulator config has {dc.height}x{dc.width}")
    srcs = []
    for k, suite in enumerate(settings["suites"]):
        kw = dict(steps=dc.steps, policy=settings["policy"], seed=settings["seed"] + k,
                  start_steps=tuple(settings["start_steps"]), batch=settings["batch"])
        if env_factory is None:
            srcs.append(env_source(suite, settings["tasks"], dc.height, control_hz=dc.control_hz, **kw))
            continue
        from eventvla_jax.eval.rollout import task_indices
        from eventvla_jax.sim.env import EnvConfig

        env = env_factory(suite, EnvConfig(image_size=dc.height, control_dt=1.0 / dc.control_hz,
                                           event_fps=dc.control_hz, events=False, render_wrist=False))
        expert = None
        if settings["policy"] != "random":
            from eventvla_jax.sim.expert import make_expert

            expert = make_expert(env, suite)
        srcs.append(env_video_source(env, task_ids=list(task_indices(env, settings["tasks"])), expert=expert, **kw))
    return srcs[0] if len(srcs) == 1 else MultiSuiteSource(srcs)


def _check_run_dir(run_dir: str, resume: bool, settings: dict) -> None:
    """Resume needs a checkpoint made from the same video source; a fresh run needs an empty run dir."""
    from eventvla_jax.train.checkpoint import CheckpointError
    from eventvla_jax.train.loop import existing_steps

    ckpt = os.path.join(run_dir, "checkpoints")
    has = bool(existing_steps(ckpt))
    if not resume:
        if has:
            raise CheckpointError(f"{ckpt} already holds checkpoints; pass --resume to continue that run or use "
                                  "another --run-dir (nothing was overwritten)")
        return
    if not has:
        raise CheckpointError(f"--resume requested but no checkpoint found in {ckpt}")
    path = os.path.join(run_dir, SOURCE_FILE)
    if os.path.exists(path):
        with open(path) as f:
            saved = json.load(f)
        if saved != settings:
            diff = sorted(k for k in set(saved) | set(settings) if saved.get(k) != settings.get(k))
            raise ValueError(f"{run_dir} was trained on another video source (differing: {diff}); drop --resume "
                             "or use another --run-dir")


def build_parser() -> argparse.ArgumentParser:
    """The full command line of this script."""
    ap = add_source_args(parser(__doc__.splitlines()[0]))
    ap.add_argument("--resume", action="store_true", help="continue from the latest checkpoint of --run-dir")
    ap.add_argument("--steps", type=int, default=None, help="override the config's num_steps")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    return ap


def main(argv=None, source=None, env_factory: Optional[Callable] = None):
    """CLI entry; ``source`` is an optional video source (see ``eventvla_jax.rgb2event.data``) that replaces
    ``--source``; ``env_factory(suite, EnvConfig) -> Env`` replaces the suite registry of ``--source env``."""
    a = build_parser().parse_args(argv)
    cfg = registry.get(a.config)
    run_dir = a.run_dir or default_dir(a.config)
    if source is not None:
        settings = {"source": "custom", "type": type(source).__name__}
    elif a.source == "env":
        settings = env_settings(a, cfg, check_registry=env_factory is None)
    else:
        env_only = [f for f, v in (("--suites", a.suites), ("--tasks", a.tasks), ("--video-policy", a.video_policy),
                                   ("--start-steps", a.start_steps), ("--env-batch", a.env_batch)) if v is not None]
        if env_only:
            raise ValueError(f"{env_only} apply to --source env only (got --source {a.source})")
        settings = {"source": "synthetic", "seed": cfg.data.seed}
    _check_run_dir(run_dir, a.resume, settings)
    if settings["source"] == "env":
        from eventvla_jax.rgb2event import split_ids

        source = make_env_source(settings, cfg, env_factory)
        train_ids, _ = split_ids(cfg.data)
        source.prefetch(list(train_ids))  # every training episode in batches, one compiled program
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, SOURCE_FILE), "w") as f:
        json.dump(settings, f, indent=1, sort_keys=True)
    res = train_rgb2event(cfg, run_dir, source=source, resume=a.resume, steps=a.steps, progress=not a.quiet)
    last = res.history[-1] if res.history else {}
    loss = f"{last['loss']:.5g}" if "loss" in last else "n/a"
    print(f"rgb2event: steps {res.start_step}->{res.end_step}, last loss {loss} (video source: {settings['source']})")
    print(f"checkpoints: {run_dir}/checkpoints  metrics: {run_dir}/metrics.jsonl")
    return res


if __name__ == "__main__":
    main()
