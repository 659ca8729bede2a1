"""The video source of an RGB-to-event simulator run, as the command-line front ends set it up.

``experiments/train_rgb2event.py --source env`` and ``eval_rgb2event.py``: the env source's settings
from the parsed switches (:func:`eventvla_jax.rgb2event.cli.add_source_args`) and :data:`ENV_DEFAULTS`
(:func:`env_settings`), the source they describe (:func:`make_env_source`; several suites as one
:class:`MultiSuiteSource`), and the run's record of its source (:data:`SOURCE_FILE`,
``video_source.json``): checked when a run resumes (:func:`check_run_dir`) and rebuilt to evaluate the
run on held-out trajectories of the same source (:func:`trained_source`).
"""
from __future__ import annotations

import argparse
import json
import os
from typing import Callable, Optional, Sequence

SOURCES = ("synthetic", "env")
VIDEO_POLICIES = ("expert", "random", "mixed")
SOURCE_FILE = "video_source.json"
TINY_TASKS = ("pick_alphabet_soup_place_basket", "pick_cream_cheese_place_basket")
ENV_DEFAULTS = {  # config -> defaults of the env source (suites, tasks or None = all, policy, start range)
    "tiny": {"suites": ("object",), "tasks": TINY_TASKS, "policy": "expert", "start_steps": (10, 40)},
    "default": {"suites": ("spatial", "object", "goal", "long"), "tasks": None, "policy": "expert",
                "start_steps": (10, 150)},
}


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
    from ..sim import tasks as tasks_lib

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
    from .data import env_source, env_video_source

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
        from ..eval.rollout import task_indices
        from ..sim.env import EnvConfig

        env = env_factory(suite, EnvConfig(image_size=dc.height, control_dt=1.0 / dc.control_hz,
                                           event_fps=dc.control_hz, events=False, render_wrist=False))
        expert = None
        if settings["policy"] != "random":
            from ..sim.expert import make_expert

            expert = make_expert(env, suite)
        srcs.append(env_video_source(env, task_ids=list(task_indices(env, settings["tasks"])), expert=expert, **kw))
    return srcs[0] if len(srcs) == 1 else MultiSuiteSource(srcs)


def check_run_dir(run_dir: str, resume: bool, settings: dict) -> None:
    """Resume needs a checkpoint made from the same video source; a fresh run needs an empty run dir."""
    from ..train.checkpoint import CheckpointError
    from ..train.loop import existing_steps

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


def trained_source(run_dir: str, cfg, env_factory=None):
    """The video source a simulator run was trained on, from its ``video_source.json``: None for the
    synthetic scenes (and for runs older than the file), the env source rebuilt from its settings for
    ``--source env``.  A run trained on a caller-supplied source cannot be rebuilt: ValueError."""
    path = os.path.join(run_dir, SOURCE_FILE)
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            settings = json.load(f)
        kind = settings["source"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is not a readable video-source record ({type(e).__name__}: {e})") from e
    if kind == "synthetic":
        return None
    if kind == "env":
        return make_env_source(settings, cfg, env_factory)
    raise ValueError(f"{run_dir} was trained on a caller-supplied video source ({settings}); pass the same source "
                     "to eval_rgb2event.main(source=...)")

