"""Train the RGB-to-event simulator (App. C): U-Net f_prei and f_ts on emulator pseudo-events.

    python experiments/train_rgb2event.py --config tiny [--run-dir runs/tiny/rgb2event] [--resume] [--steps N]
        [--source synthetic|env] [--suites object ...] [--tasks NAME ...] [--video-policy expert|random|mixed]
        [--video-seed 0] [--start-steps LO HI] [--env-batch N]

Presets: ``configs/rgb2event.py`` (``configs.get(name, "rgb2event")``: tiny / small / paper).  Trains on the training
trajectories only (the held-out ones are for ``eval_rgb2event.py``).  Video sources
(``--source``):

* ``synthetic`` (default): the :mod:`eventvla_jax.synthetic` scenes
  (:func:`eventvla_jax.rgb2event.synthetic_source`).
* ``env``: episodes of the MJX benchmark rendered at the DVS rate
  (:func:`eventvla_jax.rgb2event.env_source`: clean agentview of the suite env, the scripted expert,
  random actions or both, trajectory ``i`` of suite ``i % n_suites`` when several are given),
  at the config's image size and control rate.  Defaults per config
  (:data:`eventvla_jax.rgb2event.sources.ENV_DEFAULTS`):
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
from typing import Callable, Optional

from eventvla_jax.rgb2event import train_rgb2event
from eventvla_jax.rgb2event.cli import add_source_args, default_dir, parser, simulator_config
from eventvla_jax.rgb2event.sources import SOURCE_FILE, check_run_dir, env_settings, make_env_source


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
    cfg = simulator_config(a)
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
    check_run_dir(run_dir, a.resume, settings)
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
