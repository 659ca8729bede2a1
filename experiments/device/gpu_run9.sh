#!/bin/bash
# GPU call 9 (session 4, device time short): the long suite's experts (issue #3), policy latency at
# base with three columns (issue #4), env pipelines (b)-(d) at 1024 envs with the tiled caster (#3).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 175 python3 experiments/eval_experts.py --suite long --seeds 50 --json $OUT/experts_long.json 2>&1 | grep -v Warning | tee $OUT/experts_long.md
timeout 210 python3 experiments/bench_latency.py --config base --iters 200 --dtype bfloat16 --json $OUT/latency.json 2>&1 | grep -v Warning | tee $OUT/latency.md
timeout 150 python3 experiments/bench_env.py --envs 1024 --steps 10 --repeats 2 --pipelines b c d --json $OUT/env_1024.json 2>&1 | grep -v Warning | tee $OUT/env_1024.md
