#!/usr/bin/env bash
# one row of the Meta-World recipe ablation (2026-12-24-recipe-ablation.md, "Meta-World rows of the
# other points"): ROW [KEY=VALUE ...]. Trains the `state` preset with the row's keys on tuning seed 1,
# button-press and door-close, 40,000 env steps (resuming a run folder that is there), then scores
# the final checkpoint on fresh episodes (20 a task, evaluation seed 1000); each step is skipped when
# its output is there.
set -euo pipefail
ROW=$1; shift
sets=(); for kv in "$@"; do sets+=(--set "$kv"); done
Q=/work/scratch/s11/abl; W=/work/scratch/s11/wt; V=/work/main/.venv/bin
TASKS=button-press,door-close
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
log() { echo "$(date -u +%FT%T) $ROW $*" >> queue.log; }
mkdir -p logs done evals
if [ ! -f done/$ROW.train ]; then
  log "train start"
  res=(); [ -d $ROW ] && [ -n "$(ls -A $ROW 2>/dev/null)" ] && res=(--resume)
  $V/wm3c train --split wm3c --tasks $TASKS --preset state --env obs_mode=state --seed 1 --steps 40000 \
    "${sets[@]}" --compile on --threads 1 --out $ROW "${res[@]}" >> logs/$ROW.train 2>&1
  touch done/$ROW.train; log "train done"
fi
if [ ! -f evals/$ROW.json ]; then
  res=(); [ -f evals/$ROW.episodes.jsonl ] && res=(--resume)
  $V/compenv eval --agent wm3c:$ROW --split wm3c --phase train --tasks $TASKS \
    --episodes 20 --seed 1000 --env obs_mode=state --run seed1 --out evals/$ROW.json "${res[@]}" \
    > logs/$ROW.eval 2>&1
  log "scored"
fi
