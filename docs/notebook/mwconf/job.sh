#!/usr/bin/env bash
# one run of 2026-12-25-metaworld-confirmation.md: AGENT (wm3c|mtsac) SEED. Trains to 40,000 env
# steps (resuming a run folder that is there), scores the final checkpoint on fresh episodes (20 a
# task, evaluation seed 1000) and writes the run's rows; each step is skipped when its output is there.
set -euo pipefail
A=$1; S=$2
Q=/work/scratch/s13/conf; W=/work/scratch/s13/wt; V=/work/main/.venv/bin
TASKS=button-press,door-close
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
if [ "$A" = wm3c ]; then run=wm-s$S; else run=mt-s$S; fi
log() { echo "$(date -u +%FT%T) $run $*" >> queue.log; }
mkdir -p logs done evals rows
if [ ! -f done/$run.train ]; then
  log "train start"
  res=(); [ -d $run ] && [ -n "$(ls -A $run 2>/dev/null)" ] && res=(--resume)
  if [ "$A" = wm3c ]; then
    $V/wm3c train --split wm3c --tasks $TASKS --preset state --env obs_mode=state --seed $S --steps 40000 \
      --compile on --threads 1 --out $run "${res[@]}" >> logs/$run.train 2>&1
  else
    $V/mtsac train --preset state --split wm3c --set seed=$S --set "train_tasks=[$TASKS]" \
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
if [ ! -f rows/$A-s$S.csv ]; then
  test=(); [ "$A" = mtsac ] && test=(--test $run/eval/test.json)
  $V/python $W/scripts/metaworld_heldout.py rows --agent $A --seed $S --run $run --fresh evals/$run.json \
    "${test[@]}" --out rows/$A-s$S.csv > /dev/null
fi
