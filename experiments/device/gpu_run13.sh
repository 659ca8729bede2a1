#!/bin/bash
# GPU call 13 (prepared in session 4): the base train step at batch 128 and 256 (issue #4's MFU
# target of 35 %: batch 64 reached 28 %; larger batches fill the GPU better).
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
timeout 200 python3 experiments/bench_model.py --sizes base --batch 128 --steps 10 --no-latency --json $OUT/model_b128.json 2>&1 | grep -v Warning | tee $OUT/model_b128.md
timeout 250 python3 experiments/bench_model.py --sizes base --batch 256 --steps 10 --no-latency --json $OUT/model_b256.json 2>&1 | grep -v Warning | tee $OUT/model_b256.md
