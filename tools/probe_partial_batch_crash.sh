#!/usr/bin/env bash
# One epoch of the sweep preset with and without the last partial training batch (800 frames
# give 3333 instances: 104 full batches of 32 and one of 5). On the development machine (torch
# 2.13 CPU) the run with the partial batch crashed in oneDNN's convolution backward (exit 134 or
# 139); with data.drop_last=true it passed. Prints each run's exit code; logs in $OUT.
#   bash tools/probe_partial_batch_crash.sh [OUT]      (gdb: prefix the python call with
#   `gdb -batch -ex run -ex bt --args` to see the native stack)
set -u
OUT=${1:-outputs/probe_partial_batch}
mkdir -p "$OUT"
PY=${PY:-.venv/bin/python}
for drop in false true; do
  "$PY" src/train.py experiment=ablation_cpu model=densefusion seed=0 logger=csv \
    trainer.max_epochs=1 data.num_workers=0 data.drop_last=$drop \
    hydra.run.dir="$OUT/drop_last_$drop" > "$OUT/drop_last_$drop.log" 2>&1
  echo "data.drop_last=$drop: exit $?"
done
