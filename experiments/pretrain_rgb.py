"""Stage 1: pretrain the RGB VLA policy (action loss, no events, no LoRA).

    python experiments/pretrain_rgb.py --config tiny [--run-dir runs/tiny/pretrain_rgb] [--resume] [--steps N]

Trains on synthetic batches (``eventvla_jax.model.synthetic_batch``) until the demo dataset
exists; see ``eventvla_jax.train.stages``.
"""

from __future__ import annotations

from eventvla_jax.train.cli import default_dir, experiment, locked, parser, summary
from eventvla_jax.train.stages import pretrain_rgb


def main(argv=None):
    a = parser(__doc__.splitlines()[0]).parse_args(argv)
    exp = experiment(a)
    run_dir = a.run_dir or default_dir(a.config, "pretrain_rgb")
    with locked(run_dir):
        res = pretrain_rgb(exp, run_dir, resume=a.resume, steps=a.steps, progress=not a.quiet, data_dir=a.data)
    print(summary("pretrain_rgb", res))
    print(f"checkpoints: {run_dir}/checkpoints  metrics: {run_dir}/metrics.jsonl")


if __name__ == "__main__":
    main()
