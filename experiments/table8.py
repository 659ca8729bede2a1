"""Table 8 analogue (App. C, "Downstream validation"): Event-VLA on simulator-produced PREI vs time surface.

    python experiments/table8.py --config tiny [--out runs/table8_tiny] [--results results]
        [--stages simulator,demos,...] [--force STAGE[,STAGE]] [--quiet]

The command-line front end of :mod:`eventvla_jax.pipeline.table8` (the stages, the report; also
``python -m eventvla_jax.pipeline.table8``).
"""
from eventvla_jax.pipeline.table8 import main

if __name__ == "__main__":
    main()
