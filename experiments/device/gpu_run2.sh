#!/bin/bash
# GPU call 2 (session 2): policy train step (MFU) + latency with the sub-pixel event head; env speed rows.
source .whl/on_device.sh
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 230 python3 experiments/bench_model.py --sizes small base --steps 10 --calls 100 --json $OUT/model.json 2>&1 | grep -v Warning | tee $OUT/model.md
timeout 100 python3 experiments/bench_model.py --sizes base --batch 256 --steps 5 --no-latency --json $OUT/model256.json 2>&1 | grep -v Warning | tee $OUT/model256.md
timeout 250 python3 experiments/bench_env.py --envs 256 1024 4096 --steps 20 --repeats 3 --json $OUT/env.json 2>&1 | grep -v Warning | tee $OUT/env.md
