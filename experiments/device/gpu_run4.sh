#!/bin/bash
# GPU call 4 (session 3): ray caster dense vs tiled; env pipelines at 1024 envs; expert success, 50 seeds x 40 tasks.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 140 python3 experiments/bench_render.py --suite goal long --cameras agentview --envs 256 --json $OUT/render.json 2>&1 | grep -v Warning | tee $OUT/render.md
timeout 130 python3 experiments/bench_env.py --envs 1024 --json $OUT/env.json 2>&1 | grep -v Warning | tee $OUT/env.md
timeout 290 python3 experiments/eval_experts.py --suite all --seeds 50 --json $OUT/experts.json 2>&1 | grep -v Warning | tee $OUT/experts.md
