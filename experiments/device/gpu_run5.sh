#!/bin/bash
# GPU call 5 (prepared in session 3, for the next session): env rows on the suite scenes with the tiled
# caster, the long suite's experts, latency with the three columns. Each line prints as it goes (tee).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 150 python3 experiments/eval_experts.py --suite long --seeds 50 --json $OUT/experts_long.json 2>&1 | grep -v Warning | tee $OUT/experts_long.md
timeout 200 python3 experiments/bench_env.py --suite spatial --envs 1024 --steps 10 --repeats 2 --pipelines a b c 2>&1 | grep -v Warning | tee $OUT/env_spatial.md
timeout 200 python3 experiments/bench_latency.py --config base --iters 200 --dtype bfloat16 --json $OUT/latency.json 2>&1 | grep -v Warning | tee $OUT/latency.md
