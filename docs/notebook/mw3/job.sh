#!/usr/bin/env bash
# one run of the three-task Meta-World tuning run (2026-12-24-metaworld-three-tasks.md): AGENT (wm3c|mtsac) SEED.
# Trains to 300,000 env steps over button-press, door-close and drawer-open (100,000 a task), resuming
# a run folder that is there, then scores the final checkpoint on fresh episodes (20 a task,
# evaluation seed 1000); each step is skipped when its output is there.
set -euo pipefail
A=$1; S=$2
Q=/work/scratch/s11/mw3; W=/work/scratch/s11/wt; V=/work/main/.venv/bin
TASKS=button-press,door-close,drawer-open
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
log() { echo "$(date -u +%FT%T) $A s$S $*" >> queue.log; }
if [ "$A" = wm3c ]; then run=wm3c-s$S; else run=mt-s$S; fi
mkdir -p logs done evals
if [ ! -f done/$run.train ]; then
  log "train start"
  res=(); [ -d $run ] && [ -n "$(ls -A $run 2>/dev/null)" ] && res=(--resume)
  if [ "$A" = wm3c ]; then
    $V/wm3c train --split wm3c --tasks $TASKS --preset state --env obs_mode=state --seed $S \
      --steps 300000 --set eval_every=10000 --set checkpoint_every=5000 --compile on --threads 1 \
      --out $run "${res[@]}" >> logs/$run.train 2>&1
  else
    $V/mtsac train --preset state --split wm3c --set seed=$S --set "train_tasks=[$TASKS]" \
      --set steps=300000 --set buffer_size=300000 --set eval_every=10000 --set checkpoint_every=5000 \
      --out $run "${res[@]}" >> logs/$run.train 2>&1
  fi
  touch done/$run.train; log "train done"
fi
if [ ! -f evals/$run.json ]; then
  res=(); [ -f evals/$run.episodes.jsonl ] && res=(--resume)
  $V/compenv eval --agent $A:$run --split wm3c --phase train --tasks $TASKS \
    --episodes 20 --seed 1000 --env obs_mode=state --run seed$S --out evals/$run.json "${res[@]}" \
    > logs/$run.eval 2>&1
  log "scored"
fi
