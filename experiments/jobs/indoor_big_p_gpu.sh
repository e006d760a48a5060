#!/bin/bash
# One device call (under 9 minutes, install included): O4A indoors with a p+ big enough to
# order one move (indoor_rank_gpu.md: width 512, batch 2048, 30k steps, edge weight 10 orders
# 0.84 of states on its own vertices, 0.73 on h's codes of rendered views, where the preset's
# 128-wide p+ stays within 0.1 of chance). Quick preset, seed 0, the CPU diagnostic's settings
# (S) plus that p+ (P): train + eval (O4A, Random), then indoor_oracle's o4a_oracle_graph (the
# same p+ refitted to the oracle graph). Results: $OUT/card.txt, $OUT/log.txt,
# $OUT/results.{json,md}, $OUT/oracle.{json,md}. Environment: S, P, LIMIT.
# Run from the repo root with .whl/ carried (experiments/prepare_gpu_wheels.sh builds it).
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
S=${S:-"explore.num_trajectories=48 explore.batch=48 o4a.closure_max_distance=0.7 \
o4a.closures_per_action=null o4a.local.margin_neg=2.0 o4a.local.augment=null \
o4a.navigation.stop_threshold=1.0 o4a.navigation.repulsor_radius=1.0"}
P=${P:-"o4a.heads.geodesic_hidden=[512,512,512,512,512] o4a.geodesic.batch_size=2048 \
o4a.geodesic_fit.num_steps=30000 o4a.geodesic.edge_weight=10"}
d=/tmp/run t0=$(date +%s)
rm -rf "$d"  # a warm machine keeps /tmp: never resume another call's run
timeout "${LIMIT:-530}" bash -c "
  python3 -m experiments.cli indoor-nav --preset quick --seeds 0 --out $d --stage all \
    --no-progress --set $S $P && cp $d/results.json $d/results.md $OUT/ &&
  echo all_done_at=\$(( \$(date +%s) - $t0 ))s &&
  python3 -m experiments.indoor_oracle --preset quick --out $d --seeds 0 \
    --methods o4a_oracle_graph --set $S $P && cp $d/oracle.json $d/oracle.md $OUT/
" > "$OUT/log.txt" 2>&1
echo "rc=$? wall=$(( $(date +%s) - t0 ))s" | tee -a "$OUT/card.txt"
grep -v -i "warn\|warp" "$OUT/log.txt" | tail -30
