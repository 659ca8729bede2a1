#!/bin/bash
# GPU call 11 (session 4, 11 min of device time left): the long suite's experts (issue #3), then
# policy latency at base with the three columns (issue #4).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 175 python3 experiments/eval_experts.py --suite long --seeds 50 --json $OUT/experts_long.json 2>&1 | grep -v Warning | tee $OUT/experts_long.md
timeout 200 python3 experiments/bench_latency.py --config base --iters 100 --dtype bfloat16 --json $OUT/latency.json 2>&1 | grep -v Warning | tee $OUT/latency.md
