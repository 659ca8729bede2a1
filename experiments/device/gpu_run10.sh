#!/bin/bash
# GPU call 10 (session 4): every suite's experts on the opt-in coarse collision model (must stay
# >= 95 % per task before coarse can become the default), then the spatial sweep on coarse
# (compare with session 3's 117.5 s on the default model, same protocol).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 360 python3 experiments/eval_experts.py --suite all --seeds 50 --batch 250 --coarse --json $OUT/experts_coarse.json 2>&1 | grep -v Warning | tee $OUT/experts_coarse.md
timeout 225 python3 experiments/bench_sweep.py --config small --suites spatial --coarse --json $OUT/sweep_spatial_coarse.json 2>&1 | grep -v Warning | tee $OUT/sweep_spatial_coarse.md
