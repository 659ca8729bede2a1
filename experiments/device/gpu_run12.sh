#!/bin/bash
# GPU call 12 (prepared in session 4 for the next session): the long suite's experts at 50 seeds,
# default collisions (issue #3's last expert figure). Session 4's try at batch 500 under a 175 s limit
# printed nothing: the long scene (10,333 constraint rows per physics step, 530 control steps) needs
# more; chunks of 250 episodes print progress and each finished task's row (episodes are task-major).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 540 python3 experiments/eval_experts.py --suite long --seeds 50 --batch 250 --json $OUT/experts_long.json 2>&1 | grep -v -i warp | tee $OUT/experts_long.md
