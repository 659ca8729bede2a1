#!/bin/bash
# GPU call 5 (prepared in session 3, for the next session): the long suite's experts (default collisions),
# then every suite's experts on the opt-in coarse collision model (must stay >= 95 % per task before
# coarse can become the default). Each line prints as it goes (tee), so a time limit keeps what ran.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 170 python3 experiments/eval_experts.py --suite long --seeds 50 --json $OUT/experts_long.json 2>&1 | grep -v Warning | tee $OUT/experts_long.md
timeout 380 python3 experiments/eval_experts.py --suite all --seeds 50 --coarse --json $OUT/experts_coarse.json 2>&1 | grep -v Warning | tee $OUT/experts_coarse.md
