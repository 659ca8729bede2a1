#!/bin/bash
# GPU call 6 (prepared in session 3): env pipelines on the spatial scene, default vs coarse collisions
# (tiled caster; (b) renders one frame per control step now); policy latency, three columns, base.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 150 python3 experiments/bench_env.py --suite spatial --envs 1024 --steps 10 --repeats 2 --pipelines a b c 2>&1 | grep -v Warning | tee $OUT/env_spatial.md
timeout 150 python3 experiments/bench_env.py --suite spatial --coarse --envs 1024 --steps 10 --repeats 2 --pipelines a b c 2>&1 | grep -v Warning | tee $OUT/env_spatial_coarse.md
timeout 250 python3 experiments/bench_latency.py --config base --iters 200 --dtype bfloat16 --json $OUT/latency.json 2>&1 | grep -v Warning | tee $OUT/latency.md
