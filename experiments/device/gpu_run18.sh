#!/bin/bash
# GPU call 18 (prepared in session 5, for a session that may get one machine start): the moka-pot
# re-validation of gpu_run17 (long task 2, 50 seeds, ~250 s), then issue #4's attention comparison
# at base, batch 64 (cuDNN fused attention vs the einsum core, side by side; ~190 s).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 300 python3 experiments/eval_experts.py --suite long --tasks 2 --seeds 50 --json $OUT/experts_long_t2.json 2>&1 | grep -v -i warp | tee $OUT/experts_long_t2.md
timeout 250 python3 experiments/bench_model.py --sizes base --batch 64 --attention cudnn einsum --steps 10 --no-latency --json $OUT/model_attn.json 2>&1 | grep -v -i warp | tee $OUT/model_attn.md
