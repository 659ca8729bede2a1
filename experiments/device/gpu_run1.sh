#!/bin/bash
# GPU call 1 (session 2): train-step breakdown, learned simulator fps, PREI re-measure.
# Usage on the device machine: bash experiments/device/gpu_run1.sh   (logs under $OUT)
source .whl/on_device.sh
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 280 python3 experiments/bench_model.py --breakdown --sizes base --steps 10 --json $OUT/breakdown.json 2>&1 | grep -v Warning | tee $OUT/breakdown.md
timeout 120 python3 experiments/bench_rgb2event.py --config small --json $OUT/rgb2event.json 2>&1 | grep -v Warning | tee $OUT/rgb2event.md
timeout 120 python3 experiments/bench_events.py --no-numpy --no-dvs --repeats 5 --json $OUT/events.json 2>&1 | grep -v Warning | tee $OUT/events.md
