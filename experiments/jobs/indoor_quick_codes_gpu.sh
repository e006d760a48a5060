#!/bin/bash
# One device call (under 9 minutes, install included): does the thesis's code size (256,
# REFERENCE.md) and its data density (30,000 observations a scene) bring indoor O4A's f and
# potential toward what greedy navigation needs? Quick preset's two scenes, seed 0.
#   A: 256-d codes, 12,000 observations a scene (the round-4 settings otherwise)
#   B: 256-d codes, 30,000 observations a scene
# pose_graph_descent: the oracle graph's d_G table localised by the true poses (no network).
# Each variant: train + eval (O4A, Random), the probe, the oracle rows (o4a, o4a_rendered_next).
# Results land in $OUT/<variant>.tar.gz (the device returns at most 8 files). Each variant runs
# under `timeout` (LIMIT_A / LIMIT_B); on an H200 and an H100 (indoor_quick_codes_gpu.md) both
# were cut in the oracle rows, whose rendered rollouts do not fit beside training in one call.
# Environment: VARIANTS (default "A B"), PROBE (1: run the probe), ORACLE (the oracle rows),
# LIMIT_A / LIMIT_B (seconds), TRAJ_A / TRAJ_B (trajectories), PRESET, S (the --set list).
# Run from the repo root with .whl/ carried (experiments/prepare_gpu_wheels.sh builds it).
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
PRESET=${PRESET:-quick}
S=${S:-"explore.batch=48 o4a.local_fit.num_steps=10000 o4a.local.batch_size=128 \
o4a.closure_max_distance=0.7 o4a.closures_per_action=null o4a.local.margin_neg=2.0 \
o4a.local.augment=null o4a.navigation.stop_threshold=1.0 o4a.navigation.repulsor_radius=1.0 \
o4a.backbone.code_dim=256"}
variant() {  # name, seconds, extra --set
  local name=$1 limit=$2; shift 2
  local d=/tmp/$name t0=$(date +%s)
  mkdir -p "$d"
  timeout "$limit" bash -c "
    python3 -m experiments.cli indoor-nav --preset $PRESET --seeds 0 --out $d --stage all \
      --no-progress --set $S $* &&
    if [ ${PROBE:-1} = 1 ]; then python3 -m experiments.cli indoor-nav --preset $PRESET \
      --seeds 0 --out $d --stage probe --no-progress --set $S $*; fi &&
    python3 -m experiments.indoor_oracle --preset $PRESET --out $d --seeds 0 \
      --methods ${ORACLE:-o4a o4a_rendered_next pose_graph_descent} --set $S $*" > "$d/log.txt" 2>&1
  echo "$name rc=$? wall=$(( $(date +%s) - t0 ))s" | tee -a "$OUT/card.txt"
  tail -5 "$d/log.txt"
  find "$d" \( -name checkpoints -o -name .xla_cache \) -prune -o -type f -print | tar czf "$OUT/$name.tar.gz" -T -
}
for v in ${VARIANTS:-A B}; do
  case $v in
    A) variant A "${LIMIT_A:-250}" "explore.num_trajectories=${TRAJ_A:-48}" ;;
    B) variant B "${LIMIT_B:-290}" "explore.num_trajectories=${TRAJ_B:-120}" ;;
  esac
done
