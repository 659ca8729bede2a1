#!/bin/bash
# GPU call 17 (session 5): re-validate long/stove_on_moka_on_it (68 % in gpu_run16) after the turn_on
# retreat fix (18 cm instead of 12: the jaw caught on the microwave when it turned clockwise), 50 seeds.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 300 python3 experiments/eval_experts.py --suite long --tasks 2 --seeds 50 --json $OUT/experts_long_t2.json 2>&1 | grep -v -i warp | tee $OUT/experts_long_t2.md
# session 6: the other task whose plan turns the knob (goal/turn_on_stove, 50/50 before the fix)
timeout 200 python3 experiments/eval_experts.py --suite goal --tasks 7 --seeds 50 --json $OUT/experts_goal_t7.json 2>&1 | grep -v -i warp | tee $OUT/experts_goal_t7.md
