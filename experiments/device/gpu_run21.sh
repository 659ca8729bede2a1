#!/bin/bash
# GPU call 21 (session 7; <= 4 min): long's sweep rate at the sweep's exact shapes (500 episodes x
# 4 levels = 2,000 envs per call, policy small, random weights) over the first 40 control steps,
# default collision model: the suite that bounds the 8,000-episode sweep (short form of gpu_run20).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 210 python3 experiments/bench_sweep.py --config small --suites long --max-steps 40 --json $OUT/rate_long.json 2>&1 | grep -v Warning | tee $OUT/rate_long.md
