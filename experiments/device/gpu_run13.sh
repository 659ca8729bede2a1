#!/bin/bash
# GPU call 13 (sessions 4-5): issue #4's MFU target (35 %; batch 64 reached 28 %): the base train
# step with cuDNN's fused attention vs the einsum core, side by side in one run, at batch 64 and 128.
# Each row prints as it finishes (with its first-step loss: the two cores must agree on it).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 560 python3 experiments/bench_model.py --sizes base --batch 64 128 --attention cudnn einsum --steps 10 --no-latency --json $OUT/model_attn.json 2>&1 | grep -v Warning | tee $OUT/model_attn.md
