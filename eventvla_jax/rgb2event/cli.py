"""Argparse helpers of the RGB-to-event simulator scripts (``experiments/train_rgb2event.py``,
``eval_rgb2event.py``): the ``--config`` / ``--run-dir`` parser, the video-source switches
(:mod:`eventvla_jax.rgb2event.sources` turns them into settings) and the default run dir."""
from __future__ import annotations

import argparse
import os

import configs

from ..pipeline.overrides import add_set_argument, apply_sets
from ..pipeline.paths import ROOT
from .sources import SOURCES, VIDEO_POLICIES


def default_dir(config: str) -> str:
    return os.path.join(ROOT, "runs", config, "rgb2event")


def parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", default="tiny", help=f"named simulator config, one of {list(configs.names('rgb2event'))}")
    ap.add_argument("--run-dir", default=None, help="output directory (default: runs/<config>/rgb2event)")
    add_set_argument(ap, help="override a field of the simulator config: data.FIELD / model.FIELD / train.FIELD "
                              "(any depth, e.g. data.dvs.capacity) = VALUE (JSON or a string); repeatable")
    return ap


def simulator_config(a: argparse.Namespace):
    """The simulator preset ``a.config`` with the ``--set`` items applied (bad name / field: exit status 2)."""
    try:
        return apply_sets(configs.get(a.config, "rgb2event"), getattr(a, "sets", ()))
    except ValueError as e:
        raise SystemExit(f"error: {e}") from e


def add_source_args(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The video-source switches (``--source`` and the env source's settings; defaults:
    :data:`.sources.ENV_DEFAULTS`)."""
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
