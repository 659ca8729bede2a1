#!/bin/bash
# GPU call 22 (session 7; <= 3 min): long's physics on the GPU, shared scene vs the heaviest
# tasks.task_groups group (tasks 4 6 9: the most contact rows of the three), pipeline (a), 1024 envs.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 75 python3 experiments/bench_env.py --suite long --envs 1024 --size 16 --steps 10 --repeats 2 --pipelines a --json $OUT/long_a.json 2>&1 | grep -v -i warp | tee $OUT/long_a.md
timeout 70 python3 experiments/bench_env.py --suite long --tasks 4 6 9 --envs 1024 --size 16 --steps 10 --repeats 2 --pipelines a --json $OUT/long_g3_a.json 2>&1 | grep -v -i warp | tee $OUT/long_g3_a.md
