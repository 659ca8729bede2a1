#!/bin/bash
# GPU calls 24a/24b (prepared in session 7): the whole 8,000-episode sweep with long on its task-group
# scenes (`--split`; spatial, object and goal are one group each, so unchanged). `bash gpu_run24.sh a`:
# spatial, object, goal; copy the returned sweep.json to results/sweep_split_h100.json, then
# `bash gpu_run24.sh b`: long's three groups, resumed into the same file (--resume refuses other
# settings or another card). A call cut by its time limit keeps every finished row: rerun the same
# letter after copying the file back.
source .whl/on_device.sh
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
mkdir -p .cache/jax
if [ "$1" = a ]; then
  [ -f results/sweep_split_h100.json ] && cp results/sweep_split_h100.json $OUT/sweep.json
  timeout 555 python3 experiments/bench_sweep.py --config small --split --suites spatial object goal --resume --compile-cache .cache/jax --json $OUT/sweep.json 2>&1 | grep -v -i warp | tee $OUT/sweep_a.md
else
  cp results/sweep_split_h100.json $OUT/sweep.json || exit 1
  timeout 555 python3 experiments/bench_sweep.py --config small --split --suites spatial object goal long --resume --compile-cache .cache/jax --json $OUT/sweep.json 2>&1 | grep -v -i warp | tee $OUT/sweep_b.md
fi
# the compile cache comes back too (extract it to .cache/jax here and carry it: a fresh machine then
# skips the compiles of the rows already compiled)
tar -C .cache -czf $OUT/jax_cache.tgz jax && ls -la $OUT/jax_cache.tgz
