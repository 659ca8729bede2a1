"""Stage 2: distill the event encoder from the frozen stage-1 RGB encoder (App. A.2).

    python experiments/distill_events.py --config tiny [--pretrain-dir runs/tiny/pretrain_rgb]
        [--run-dir runs/tiny/distill_events] [--resume] [--steps N]

Paired RGB / PREI samples are synthetic until the demo dataset exists (8:2 train / val split);
validation metrics (MSE_patch, R@1 both ways, Patch Acc@5, CKA) go to metrics.jsonl.
"""

from __future__ import annotations

from eventvla_jax.train.cli import default_dir, experiment, locked, parser, summary
from eventvla_jax.train.stages import distill_events


def main(argv=None):
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--pretrain-dir", default=None, help="stage-1 run dir (default: runs/<config>/pretrain_rgb)")
    a = ap.parse_args(argv)
    exp = experiment(a)
    run_dir = a.run_dir or default_dir(a.config, "distill_events")
    pre = a.pretrain_dir or default_dir(a.config, "pretrain_rgb")
    with locked(run_dir):
        res = distill_events(exp, run_dir, pre, resume=a.resume, steps=a.steps, progress=not a.quiet, data_dir=a.data)
    print(summary("distill_events", res))
    print(f"checkpoints: {run_dir}/checkpoints  metrics: {run_dir}/metrics.jsonl")


if __name__ == "__main__":
    main()
