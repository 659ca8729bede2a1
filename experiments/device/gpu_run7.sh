#!/bin/bash
# GPU call 7 (prepared in session 3): the whole 8,000-episode sweep (issue #6's figure), compile timed
# apart. Pass --coarse as $1 once the coarse experts are validated (gpu_run5.sh).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 580 python3 experiments/bench_sweep.py --config small $1 --json $OUT/sweep.json 2>&1 | grep -v Warning | tee $OUT/sweep.md
