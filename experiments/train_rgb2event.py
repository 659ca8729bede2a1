"""Train the RGB-to-event simulator (App. C): U-Net f_prei and f_ts on emulator pseudo-events.

    python experiments/train_rgb2event.py --config tiny [--run-dir runs/tiny/rgb2event] [--resume] [--steps N]

Configs: ``configs/_rgb2event.py`` (tiny / small / base).  Trains on the training
trajectories only (the held-out ones are for ``eval_rgb2event.py``); the video source is
the synthetic scene until the MJX benchmark's renderer is passed to :func:`main`.
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from configs import _rgb2event as registry  # noqa: E402
from eventvla_jax.rgb2event import train_rgb2event  # noqa: E402


def default_dir(config: str) -> str:
    return os.path.join(ROOT, "runs", config, "rgb2event")


def parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", default="tiny", help=f"named simulator config, one of {list(registry.names())}")
    ap.add_argument("--run-dir", default=None, help="output directory (default: runs/<config>/rgb2event)")
    return ap


def main(argv=None, source=None):
    """CLI entry; ``source`` is an optional video source (see ``eventvla_jax.rgb2event.data``)."""
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--resume", action="store_true", help="continue from the latest checkpoint of --run-dir")
    ap.add_argument("--steps", type=int, default=None, help="override the config's num_steps")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    a = ap.parse_args(argv)
    cfg = registry.get(a.config)
    run_dir = a.run_dir or default_dir(a.config)
    res = train_rgb2event(cfg, run_dir, source=source, resume=a.resume, steps=a.steps, progress=not a.quiet)
    last = res.history[-1] if res.history else {}
    loss = f"{last['loss']:.5g}" if "loss" in last else "n/a"
    print(f"rgb2event: steps {res.start_step}->{res.end_step}, last loss {loss}")
    print(f"checkpoints: {run_dir}/checkpoints  metrics: {run_dir}/metrics.jsonl")
    return res


if __name__ == "__main__":
    main()
