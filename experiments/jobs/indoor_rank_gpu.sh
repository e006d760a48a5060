#!/bin/bash
# One device call (under 9 minutes, install included): can a bigger or longer-trained p+ order
# one move's change of d_G at all? Trains the quick preset's run (seed 0, S below: the CPU
# diagnostic's settings) through its heads, then `experiments.indoor_rank` with p+ refits to
# the oracle graph of growing capacity and schedule (SPECS). On CPU (indoor_rank_cpu.md) every
# p+ up to 20k steps and an edge weight of 1000 stays within 0.1 of chance, where the oracle
# table localised by h's codes of the same views agrees on 0.76-0.79 of states.
# Results: $OUT/card.txt, $OUT/rank_{a,b}.{json,md}, $OUT/log.txt. Environment: S, SPECS_A,
# SPECS_B, F (--f refits of f, in the first call), LIMIT.
# Run from the repo root with .whl/ carried (experiments/prepare_gpu_wheels.sh builds it).
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
S=${S:-"explore.num_trajectories=48 explore.batch=48 o4a.closure_max_distance=0.7 \
o4a.closures_per_action=null o4a.local.margin_neg=2.0 o4a.local.augment=null \
o4a.navigation.stop_threshold=1.0 o4a.navigation.repulsor_radius=1.0 o4a.geodesic.edge_weight=0.0"}
# two indoor_rank calls, so that a cut second one leaves the first's results (SPECS_B="": one)
SPECS_A=${SPECS_A:-"steps=30000,edge_weight=10 width=512,batch=2048,steps=30000,edge_weight=10"}
SPECS_B=${SPECS_B-"width=1024,depth=8,batch=1024,steps=30000,edge_weight=10"}
d=/tmp/run t0=$(date +%s)
rm -rf "$d"  # a warm machine keeps /tmp: never resume another call's run
F=${F:-}
rank() {  # tag, specs[, f specs]
  python3 -m experiments.indoor_rank --preset quick --out $d --seeds 0 --p-plus $2 \
    ${3:+--f $3} --set $S &&
    cp "$d/rank.json" "$OUT/rank_$1.json" && cp "$d/rank.md" "$OUT/rank_$1.md"
}
export -f rank; export d S OUT F
timeout "${LIMIT:-510}" bash -c "
  python3 -m experiments.cli indoor-nav --preset quick --seeds 0 --out $d --stage heads \
    --no-progress --set $S &&
  echo heads_done_at=\$(( \$(date +%s) - $t0 ))s && rank a '$SPECS_A' '$F' &&
  echo a_done_at=\$(( \$(date +%s) - $t0 ))s && { [ -z '$SPECS_B' ] || rank b '$SPECS_B'; }
" > "$OUT/log.txt" 2>&1
echo "rc=$? wall=$(( $(date +%s) - t0 ))s" | tee -a "$OUT/card.txt"
grep -v -i "warn\|warp" "$OUT/log.txt" | tail -40
