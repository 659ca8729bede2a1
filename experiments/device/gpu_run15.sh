#!/bin/bash
# GPU call 15 (session 5): the whole bench_env table — (a)-(d) at 256 / 1024 / 4096 envs on the
# default tabletop with the tiled caster (issue #3's four speed rows; (d) and the 256 / 4096 rows were
# never measured). Each row prints as soon as it is timed, so a time limit keeps the finished ones.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 560 python3 experiments/bench_env.py --envs 1024 256 4096 --steps 10 --repeats 2 --json $OUT/env_all.json 2>&1 | grep -v Warning | tee $OUT/env_all.md
