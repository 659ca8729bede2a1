#!/bin/bash
# GPU call 23 (prepared in session 7; ~8 min): validate the long suite's task-group scenes
# (`--split`, tasks.task_groups: 3 envs of 3-4 tasks without the other groups' parked objects) with
# the scripted experts at 50 seeds per task (must stay >= 95 % before --split can be the default),
# then long's physics on the GPU, shared scene vs each group, pipeline (a) at 1024 envs.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 300 python3 experiments/eval_experts.py --suite long --seeds 50 --split --json $OUT/experts_long_split.json 2>&1 | grep -v -i warp | tee $OUT/experts_long_split.md
for t in "" "0 1 7" "2 3 5 8" "4 6 9"; do
  timeout 60 python3 experiments/bench_env.py --suite long ${t:+--tasks $t} --envs 1024 --size 16 --steps 10 --repeats 2 --pipelines a 2>&1 | grep -E "scene:|\| 1024" | tee -a $OUT/long_physics.md
done
