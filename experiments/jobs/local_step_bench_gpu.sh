#!/bin/bash
# The paper preset's local step piece by piece (experiments/local_step_bench.py) on the device:
# one call of about 2-3 minutes, install and compiles included (97 s on an H200 before the step
# kept its backward pass); back: local_step_gpu.{json,md}.
#   bash experiments/jobs/local_step_bench_gpu.sh   (from the repo root, .whl/ carried)
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
timeout "${LIMIT:-400}" python3 -m experiments.local_step_bench --preset "${PRESET:-paper}" \
  --steps "${STEPS:-20}" --out "$OUT/local_step_gpu" > "$OUT/log.txt" 2>&1
echo "rc=$?" | tee -a "$OUT/card.txt"
grep -v -i "warn\|warp" "$OUT/log.txt" | tail -20
