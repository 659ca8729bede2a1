#!/bin/bash
# GPU call 8 (session 4, for the next session): policy latency at base, three columns, LoRA adapters vs merged (issue #4 dLat), then the env
# pipelines (b)-(d) on the default tabletop with the tiled caster at 1024 envs, (c) at 256 and 4096
# (issue #3 speed rows). Every script prints as it goes.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 300 python3 experiments/bench_latency.py --config base --iters 100 --dtype bfloat16 --lora adapters merged --json $OUT/latency.json 2>&1 | grep -v Warning | tee $OUT/latency.md
timeout 150 python3 experiments/bench_env.py --envs 1024 --steps 10 --repeats 2 --pipelines b c d --json $OUT/env_1024.json 2>&1 | grep -v Warning | tee $OUT/env_1024.md
timeout 120 python3 experiments/bench_env.py --envs 256 4096 --steps 10 --repeats 2 --pipelines c --json $OUT/env_c.json 2>&1 | grep -v Warning | tee $OUT/env_c.md
