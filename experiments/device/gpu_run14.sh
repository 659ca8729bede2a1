#!/bin/bash
# GPU calls 14a/14b (prepared in session 4): the whole 8,000-episode sweep in two calls (one call's
# 10-minute limit cannot hold it). `bash gpu_run14.sh a [--coarse]`: spatial, object, goal; then copy
# the returned sweep.json to results/sweep_h100.json and `bash gpu_run14.sh b [--coarse]`: long,
# resumed into the same file (bench_sweep --resume refuses other settings or another card).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
if [ "$1" = a ]; then
  timeout 580 python3 experiments/bench_sweep.py --config small --suites spatial object goal $2 --json $OUT/sweep.json 2>&1 | grep -v Warning | tee $OUT/sweep_a.md
else
  cp results/sweep_h100.json $OUT/sweep.json || exit 1
  timeout 580 python3 experiments/bench_sweep.py --config small --suites spatial object goal long $2 --resume --json $OUT/sweep.json 2>&1 | grep -v Warning | tee $OUT/sweep_b.md
fi
