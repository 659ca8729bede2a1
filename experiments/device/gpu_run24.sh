#!/bin/bash
# GPU calls 24a/24b (prepared in session 7): the whole 8,000-episode sweep with long on its task-group
# scenes (`--split`; spatial, object and goal are one group each, so unchanged). `bash gpu_run24.sh a`:
# spatial, object, goal; copy the returned sweep.json to the resume file (2nd argument), then
# `bash gpu_run24.sh b`: long's three groups, resumed into the same file (--resume refuses other
# settings or another card). A call cut by its time limit keeps every finished row: rerun the same
# letter after copying the file back.
source .whl/on_device.sh
F=${2:-results/sweep_split.json}  # the resume file (session 8 ran it as results/sweep_split_h100.json; the card was an H200)
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
mkdir -p .cache/jax
if [ "$1" = a ]; then
  [ -f $F ] && cp $F $OUT/sweep.json
  timeout 555 python3 experiments/bench_sweep.py --config small --split --suites spatial object goal --resume --compile-cache .cache/jax --json $OUT/sweep.json 2>&1 | grep -v -i warp | tee $OUT/sweep_a.md
else
  cp $F $OUT/sweep.json || exit 1
  timeout 555 python3 experiments/bench_sweep.py --config small --split --suites spatial object goal long --resume --compile-cache .cache/jax --json $OUT/sweep.json 2>&1 | grep -v -i warp | tee $OUT/sweep_b.md
fi
# the compile cache comes back too (extract it to .cache/jax here and carry it: a fresh machine then
# skips the compiles of the rows already compiled; only if it is under $OUT's 16 MiB per file: after
# call b of session 8 it was 20 MB and did not come back)
tar -C .cache -czf $OUT/jax_cache.tgz jax && ls -la $OUT/jax_cache.tgz
