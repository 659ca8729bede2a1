#!/bin/bash
# GPU call 3 (session 2): expert success over 50 seeds per task (all 40 tasks); the 8,000-episode sweep.
source .whl/on_device.sh
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 300 python3 experiments/eval_experts.py --suite all --seeds 50 --json $OUT/experts.json 2>&1 | grep -v Warning | tee $OUT/experts.md
timeout 280 python3 experiments/bench_sweep.py --config small --json $OUT/sweep.json 2>&1 | grep -v Warning | tee $OUT/sweep.md
