#!/bin/bash
# GPU call 16 (session 5): if the session gets one call only — bench_env (b)-(d) at 1024 envs with the
# tiled caster ((d) was never measured; (b), (c) last measured before the tiled caster), then the long
# suite's experts in chunks of 250 (task-major: the first chunk is tasks 0-4, and each finished task's
# row prints at once; `eval_experts.py --suite long --tasks 5,6,7,8,9` finishes the rest elsewhere).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 150 python3 experiments/bench_env.py --envs 1024 --steps 10 --repeats 2 --pipelines d c b --json $OUT/env_1024.json 2>&1 | grep -v Warning | tee $OUT/env_1024.md
timeout 420 python3 experiments/eval_experts.py --suite long --seeds 50 --batch 250 --json $OUT/experts_long.json 2>&1 | grep -v -i warp | tee $OUT/experts_long.md
