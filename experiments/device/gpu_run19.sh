#!/bin/bash
# GPU call 19 (prepared in session 6; ~7 min): issue #4's cuDNN attention row after the padding fix of
# layers.fused_attention (base, batch 64, beside the einsum core: same init, the first-step losses
# must agree), then the fused DVS change of session 6 in the env ((c) and (b) at 1024 envs: compare
# with session 6's 7,349 / 15,067 in BENCHMARKS.md) and in bench_events' DVS table.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 260 python3 experiments/bench_model.py --sizes base --batch 64 --attention cudnn einsum --steps 10 --no-latency --json $OUT/model_attn.json 2>&1 | grep -v -i warp | tee $OUT/model_attn.md
timeout 100 python3 experiments/bench_env.py --envs 1024 --steps 10 --repeats 2 --pipelines c b --json $OUT/env_1024_cb.json 2>&1 | grep -v Warning | tee $OUT/env_1024_cb.md
timeout 60 python3 experiments/bench_events.py --events 1e5 --res 128x128 --no-numpy --repeats 3 2>&1 | grep -v -i warp | tee $OUT/dvs.md
