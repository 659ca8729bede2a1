#!/bin/bash
# GPU call 20 (session 7; ~9 min): the sweep's per-suite rates at its exact shapes (500 episodes x
# 4 levels = 2,000 envs per call, policy small, random weights) over the first 40 control steps of
# every suite, default collision model, then long on the coarse model (the suite that bounds the
# 8,000-episode sweep). Rates, not the full sweep: the full one does not fit this session's budget.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 340 python3 experiments/bench_sweep.py --config small --max-steps 40 --json $OUT/rate_default.json 2>&1 | grep -v Warning | tee $OUT/rate_default.md
timeout 220 python3 experiments/bench_sweep.py --config small --suites long --coarse --max-steps 40 --json $OUT/rate_long_coarse.json 2>&1 | grep -v Warning | tee $OUT/rate_long_coarse.md
