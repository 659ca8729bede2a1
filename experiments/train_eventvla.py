"""Stage 3: train Event-VLA (LoRA on the backbone + all new modules, Eq. 12 objective).

    python experiments/train_eventvla.py --config tiny [--pretrain-dir runs/tiny/pretrain_rgb]
        [--distill-dir runs/tiny/distill_events | --no-distill] [--run-dir runs/tiny/train_eventvla]
        [--resume] [--steps N]

Starts from the stage-1 checkpoint and (unless --no-distill) the stage-2 event encoder;
trains on synthetic batches until the demo dataset exists.
"""

from __future__ import annotations

from eventvla_jax.train.cli import default_dir, experiment, locked, parser, summary
from eventvla_jax.train.stages import train_eventvla


def main(argv=None):
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--pretrain-dir", default=None, help="stage-1 run dir (default: runs/<config>/pretrain_rgb)")
    ap.add_argument("--distill-dir", default=None, help="stage-2 run dir (default: runs/<config>/distill_events)")
    ap.add_argument("--no-distill", action="store_true", help="keep the randomly initialised event encoder")
    a = ap.parse_args(argv)
    exp = experiment(a)
    run_dir = a.run_dir or default_dir(a.config, "train_eventvla")
    pre = a.pretrain_dir or default_dir(a.config, "pretrain_rgb")
    dist = None if a.no_distill else (a.distill_dir or default_dir(a.config, "distill_events"))
    with locked(run_dir):
        res = train_eventvla(exp, run_dir, pre, dist, resume=a.resume, steps=a.steps, progress=not a.quiet,
                             data_dir=a.data)
    print(summary("train_eventvla", res))
    print(f"checkpoints: {run_dir}/checkpoints  metrics: {run_dir}/metrics.jsonl")


if __name__ == "__main__":
    main()
