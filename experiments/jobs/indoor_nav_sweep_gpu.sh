#!/bin/bash
# One device call (under 9 minutes, install included): O4A's rows per Algorithm 1 setting
# (repulsor radius, STOP threshold, buffer, the oracle's STOP) on the quick preset's run (SEEDS),
# the CPU diagnostic's settings (S) plus P (default: the p+ 512 wide on a 2048 batch that orders
# one move, indoor_rank_gpu.md). Trains through the heads (exported), then
# `experiments.indoor_nav_sweep --pick` (validation episodes; the best own-STOP setting on the
# test episodes). Results: $OUT/card.txt,
# $OUT/log.txt, $OUT/nav_sweep_seedS.{json,md} and the export's model_seedS.json (its stage
# timings) per seed S. Environment: S, P, X (more --set
# items, e.g. the reach head's), NAV (the --nav specs), SEEDS (default 0; several run one after
# the other), LIMIT. Round 10's forward term, for instance: S with o4a.closure_max_distance=0.55
# and X="o4a.local.forward_weight=1.0" (indoor_terms_cpu.md).
# Run from the repo root with .whl/ carried (experiments/prepare_gpu_wheels.sh builds it).
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
S=${S:-"explore.num_trajectories=48 explore.batch=48 o4a.closure_max_distance=0.7 \
o4a.closures_per_action=null o4a.local.margin_neg=2.0 o4a.local.augment=null \
o4a.navigation.stop_threshold=1.0 o4a.navigation.repulsor_radius=1.0"}
P=${P-"o4a.heads.geodesic_hidden=[512,512,512,512,512] o4a.geodesic.batch_size=2048 \
o4a.geodesic_fit.num_steps=30000 o4a.geodesic.edge_weight=10"}
# the first call's (indoor_nav_sweep_gpu.md): oracle_stop=1 radius=2.2,oracle_stop=1
# radius=3,oracle_stop=1 stop=1.5 stop=2 radius=2.2,stop=1.5 radius=2.2,stop=2
# radius=2.2,buffer=50,oracle_stop=1
NAV=${NAV:-"radius=3,oracle_stop=1 radius=4,oracle_stop=1 radius=3,buffer=50,oracle_stop=1 \
radius=3,stop=1.5 radius=3,geodesic_stop=1,stop=3 radius=3,geodesic_stop=1,stop=4.5 \
radius=3,geodesic_stop=1,stop=6 radius=2.2,geodesic_stop=1,stop=4.5"}
X=${X:-}
SEEDS=${SEEDS:-0}
# one seed after the other, each seed's results copied out as soon as they exist (a call that
# runs out of time keeps the seeds it finished); later seeds reuse the first's compiled
# programs through JAX's persistent compilation cache
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.5
# a fresh workdir per call: a warm machine keeps /tmp between calls, and a run of other
# settings in the same seed's folder would resume (or, since the stage records, refuse) it
d=/tmp/run t0=$(date +%s)
rm -rf "$d"
timeout "${LIMIT:-520}" bash -c "
  for s in $SEEDS; do
    python3 -m experiments.cli indoor-nav --preset quick --seeds \$s --out $d --stage heads \
      --no-progress --set $S $P $X &&
    echo seed_\${s}_heads_done_at=\$(( \$(date +%s) - $t0 ))s &&
    python3 -m experiments.indoor_nav_sweep --preset quick --out $d --seeds \$s --pick \
      --nav $NAV --set $S $P $X &&
    cp $d/nav_sweep.json $OUT/nav_sweep_seed\$s.json && cp $d/nav_sweep.md $OUT/nav_sweep_seed\$s.md &&
    cp $d/seed_\$s/model/model.json $OUT/model_seed\$s.json &&
    echo seed_\${s}_done_at=\$(( \$(date +%s) - $t0 ))s || exit 1
  done
" > "$OUT/log.txt" 2>&1
echo "rc=$? wall=$(( $(date +%s) - t0 ))s" | tee -a "$OUT/card.txt"
grep -v -i "warn\|warp" "$OUT/log.txt" | grep "done_at\|^| \|rc=" | tail -30
