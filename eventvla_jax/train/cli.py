"""Shared argparse front end of the three stage scripts (``experiments/pretrain_rgb.py``,
``distill_events.py``, ``train_eventvla.py``): the common switches, the default run dir, the summary
line and the run-dir lock."""

from __future__ import annotations

import argparse
import contextlib
import os

import configs

from ..pipeline.lock import LockError, acquire, release
from ..pipeline.overrides import add_set_argument, apply_experiment_overrides
from ..pipeline.paths import ROOT


def default_dir(config: str, stage: str) -> str:
    return os.path.join(ROOT, "runs", config, stage)


def parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", default="tiny", help=f"named config, one of {list(configs.names())}")
    ap.add_argument("--run-dir", default=None, help="output directory (default: runs/<config>/<stage>)")
    ap.add_argument("--resume", action="store_true", help="continue from the latest checkpoint of --run-dir")
    ap.add_argument("--steps", type=int, default=None, help="override the config's num_steps")
    ap.add_argument("--data", default=None, help="demo dataset folder (default: synthetic batches)")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    add_set_argument(ap, help="override a field of the experiment: policy.FIELD / pretrain. / distill. / train. / "
                                   "stages.FIELD (all three) / exp.FIELD = VALUE (JSON or a string); repeatable")
    return ap


def experiment(a: argparse.Namespace):
    """The experiment preset ``a.config`` with the ``--set`` items applied (bad name / field: exit status 2)."""
    try:
        return apply_experiment_overrides(configs.get(a.config), a.sets)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from e


def summary(stage: str, res) -> str:
    last = res.history[-1] if res.history else {}
    loss = f"{last['loss']:.5g}" if "loss" in last else "n/a"
    ev = ""
    if res.evals:
        ev = " | val " + ", ".join(f"{k}={v:.4g}" for k, v in res.evals[-1].items()
                                   if k not in ("kind", "step", "time"))
    return f"{stage}: steps {res.start_step}->{res.end_step}, last loss {loss}{ev}"


@contextlib.contextmanager
def locked(run_dir: str):
    """Hold the lock of ``run_dir`` (:mod:`eventvla_jax.pipeline.lock`) while the stage runs; a folder
    another live process holds ends the script with the holder named (exit status 1)."""
    try:
        path = acquire(run_dir)
    except LockError as e:
        raise SystemExit(f"error: {e}") from e
    try:
        yield path
    finally:
        release(path)
