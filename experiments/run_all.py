"""The main job: demos -> stage 1 -> stage 2 -> stage 3 per method -> evaluation -> latency -> report.

    python experiments/run_all.py --config tiny             # CPU, minutes
    python experiments/run_all.py --config small            # one GPU
    python experiments/run_all.py --config paper            # the paper's protocol (base model)
        [--out runs/<config>] [--stages demos,pretrain_rgb,...] [--force STAGE[,STAGE]] [--dry-run] [--quiet]
        [--set SECTION.FIELD=VALUE ...] [--event-source runs/<config>/rgb2event[:learned_prei|:learned_ts]]
        [--export DIR] [--import MANIFEST]
    python experiments/run_all.py --from results/policies/NAME.manifest.json   # evaluate released policies

The command-line front end of :mod:`eventvla_jax.pipeline.main_job` (the stages, resuming, the
checks; also ``python -m eventvla_jax.pipeline.main_job``).
"""
from eventvla_jax.pipeline.main_job import cli

if __name__ == "__main__":
    cli()
