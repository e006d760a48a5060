#!/bin/bash
# One stage of the indoor paper preset (Table 4.3 at the thesis's scale) as one device call of
# under 9 minutes, install included. Each stage's files come back under $OUT and are what the
# next call carries (at most 8 files of 16 MiB each come back; a call carries 64 MiB, the
# wheels' 21 MB included):
#   STAGE=local  trains h + f-dagger; back: the hand-off (handoff-*.safetensors, 22.5 MB in
#                bfloat16, handoff.json, inputs.json) and train_local.json (the stage timings).
#                With X="o4a.local_slices=N ..." one call trains one slice of the stage; the
#                next slice's call carries the last hand-off in $FROM (no default: the first
#                slice starts from nothing), and STAGE=heads carries the last slice's.
#   STAGE=heads  needs the hand-off in $FROM (default runs/paper_handoff, carried); builds the
#                graphs, trains f and p+ and exports; back: the export (o4a-*.safetensors, about
#                34 MB in bfloat16, model.json) and train_heads.json.
#   STAGE=eval   needs the export in $FROM (default runs/paper_model, carried); evaluates
#                METHODS (default o4a); back: results.{json,md} and eval_<method>.json.
#   STAGE=sweep  needs the export in $FROM too; runs experiments.indoor_nav_sweep on it with
#                TOOL_ARGS (its own arguments, e.g. "--test-episodes --nav oracle_stop=1": O4A
#                with the run's settings, with the oracle's STOP, and Random, on the same
#                episodes); back: nav_sweep.{json,md}.
#   STAGE=replay needs the export in $FROM too; runs experiments.indoor_stop_replay on it with
#                TOOL_ARGS (e.g. "--nav warp=2 --episodes 50 --stop stop=3 stop=3.5,patience=2":
#                stop settings scored on one rollout a bin); back: stop_replay.{json,md}, or
#                stop_replay.partial.json (the bins done) when LIMIT cut it short.
# The exploration data are regenerated from the seed in every call that trains (on the device,
# seconds). Environment: STAGE, SEED (default 0), FROM, METHODS, TOOL_ARGS, X (more --set
# items), LIMIT, PRESET (default paper; PRESET=tiny walks the stages on a CPU in a minute
# each, as tests/test_jobs.py does, with OUT set to a folder of one's own).
# Example, from the repo root with .whl/ carried:
#   STAGE=local bash experiments/jobs/indoor_paper_gpu.sh
#   (copy the returned hand-off files to runs/paper_handoff/, then carry it:)
#   STAGE=heads bash experiments/jobs/indoor_paper_gpu.sh
set -u
. experiments/jobs/_setup.sh  # wheels, PYTHONPATH, OUT, $OUT/card.txt
STAGE=${STAGE:?STAGE=local, heads, eval, sweep or replay}
SEED=${SEED:-0}
PRESET=${PRESET:-paper}
X=${X:-}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache} JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.5
d=${WORK:-/tmp/paper} t0=$(date +%s)
s=$d/seed_$SEED
rm -rf "$d"
case $STAGE in
  local)  # a later slice of a sliced local stage (o4a.local_slices > 1) goes on from $FROM
    if [ -n "${FROM:-}" ]; then
      ls "$FROM"/handoff-*.safetensors "$FROM"/handoff.json "$FROM"/inputs.json > /dev/null || exit 2
      mkdir -p "$s/checkpoints/local" && cp "$FROM"/handoff* "$FROM"/inputs.json "$s/checkpoints/local/"
    fi ;;
  heads)
    FROM=${FROM:-runs/paper_handoff}
    ls "$FROM"/handoff-*.safetensors "$FROM"/handoff.json "$FROM"/inputs.json > /dev/null || exit 2
    mkdir -p "$s/checkpoints/local" && cp "$FROM"/handoff* "$FROM"/inputs.json "$s/checkpoints/local/" ;;
  eval|sweep|replay)
    FROM=${FROM:-runs/paper_model}
    ls "$FROM"/o4a-*.safetensors "$FROM"/model.json > /dev/null || exit 2
    mkdir -p "$s/model" && cp "$FROM"/o4a-*.safetensors "$FROM"/model.json "$s/model/" ;;
  *) echo "STAGE must be local, heads, eval, sweep or replay, got $STAGE" >&2; exit 2 ;;
esac
# what runs: the pipeline's stage, or for sweep / replay the tool with its own arguments
program=(experiments.cli indoor-nav --stage "$STAGE" --no-progress)
[ "$STAGE" = eval ] && program+=(--methods ${METHODS:-o4a})
[ "$STAGE" = sweep ] && program=(experiments.indoor_nav_sweep ${TOOL_ARGS:-})
[ "$STAGE" = replay ] && program=(experiments.indoor_stop_replay ${TOOL_ARGS:-})
set_items=()
[ -n "$X" ] && set_items=(--set $X)
timeout "${LIMIT:-520}" python3 -m "${program[@]}" --preset "$PRESET" --seeds "$SEED" --out "$d" \
  "${set_items[@]}" > "$OUT/log.txt" 2>&1
rc=$?
echo "stage=$STAGE rc=$rc wall=$(( $(date +%s) - t0 ))s" | tee -a "$OUT/card.txt"
case $STAGE in
  local) cp "$s"/checkpoints/local/handoff* "$s"/checkpoints/local/inputs.json "$OUT"/ ;;
  heads) cp "$s"/model/* "$OUT"/ ;;
  eval) cp "$d"/results.json "$d"/results.md "$s"/eval_*.json "$OUT"/ ;;
  sweep) cp "$d"/nav_sweep.json "$d"/nav_sweep.md "$OUT"/ ;;
  replay) cp "$d"/stop_replay.json "$d"/stop_replay.md "$OUT"/ || cp "$s"/stop_replay.partial.json "$OUT"/ ;;
esac
cp "$s/train_$STAGE.json" "$s/metrics.jsonl" "$OUT"/ 2>/dev/null  # metrics: the step rate, even after a timeout
grep -v -i "warn\|warp" "$OUT/log.txt" | tail -15
ls -la "$OUT"
