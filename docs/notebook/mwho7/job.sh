#!/usr/bin/env bash
# one held-out Meta-World run of 2026-12-25-metaworld-heldout-p7.md: SEED. Trains the `state` preset
# with point 7's keys to 40,000 env steps (resuming a run folder that is there), scores the final
# checkpoint on fresh episodes (20 a task, evaluation seed 1000) and writes the run's rows; each step
# is skipped when its output is there.
set -euo pipefail
S=$1; run=p7-s$S
Q=/work/scratch/s12/ho7; W=/work/scratch/s11/wt; V=/work/main/.venv/bin
TASKS=button-press,door-close
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
log() { echo "$(date -u +%FT%T) $run $*" >> queue.log; }
mkdir -p logs done evals rows
if [ ! -f done/$run.train ]; then
  log "train start"
  res=(); [ -d $run ] && [ -n "$(ls -A $run 2>/dev/null)" ] && res=(--resume)
  $V/wm3c train --split wm3c --tasks $TASKS --preset state --env obs_mode=state --seed $S --steps 40000 \
    --set behavior_eps=1e-5 --set behavior_grad_clip=100 --set initial_state=learned \
    --compile on --threads 1 --out $run "${res[@]}" >> logs/$run.train 2>&1
  touch done/$run.train; log "train done"
fi
if [ ! -f evals/$run.json ]; then
  res=(); [ -f evals/$run.episodes.jsonl ] && res=(--resume)
  $V/compenv eval --agent wm3c:$run --split wm3c --phase train --tasks $TASKS \
    --episodes 20 --seed 1000 --env obs_mode=state --run seed$S --out evals/$run.json "${res[@]}" \
    > logs/$run.eval 2>&1
  log "scored"
fi
[ -f rows/wm3c-p7-s$S.csv ] || $V/python $W/scripts/metaworld_heldout.py rows --agent wm3c-p7 --seed $S \
  --run $run --fresh evals/$run.json --out rows/wm3c-p7-s$S.csv > /dev/null
