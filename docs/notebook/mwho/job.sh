#!/usr/bin/env bash
# one held-out Meta-World run (2026-12-24-metaworld-heldout.md): AGENT (wm3c|mtsac) SEED.
# Trains to 40,000 env steps (resuming a run folder that is there), then scores the final checkpoint
# on fresh episodes (20 a task, evaluation seed 1000); each step is skipped when its output is there.
# Its rows are written afterwards with scripts/metaworld_heldout.py rows (README.md).
set -euo pipefail
A=$1; S=$2
Q=/work/scratch/s10/mwho; W=/work/scratch/s10/wmw; V=/work/main/.venv/bin
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
log() { echo "$(date -u +%FT%T) $A s$S $*" >> queue.log; }
if [ "$A" = wm3c ]; then run=mw-b-s$S; else run=mt-s$S; fi
if [ ! -f done/$run.train ]; then
  log "train start"
  res=(); [ -d $run ] && [ -n "$(ls -A $run 2>/dev/null)" ] && res=(--resume)
  if [ "$A" = wm3c ]; then
    $V/wm3c train --split wm3c --tasks button-press,door-close --preset state --env obs_mode=state --seed $S \
      --steps 40000 --set actor_grad=dynamics --set actor_entropy=3e-3 --set action_bound=rescale \
      --set actor_detach_input=true --compile on --threads 1 --out $run "${res[@]}" >> logs/$run.train 2>&1
  else
    $V/mtsac train --preset state --split wm3c --set seed=$S --set "train_tasks=[button-press,door-close]" \
      --out $run "${res[@]}" >> logs/$run.train 2>&1
  fi
  mkdir -p done; touch done/$run.train; log "train done"
fi
if [ ! -f evals/$run.json ]; then
  mkdir -p evals
  res=(); [ -f evals/$run.episodes.jsonl ] && res=(--resume)
  $V/compenv eval --agent $A:$run --split wm3c --phase train --tasks button-press,door-close \
    --episodes 20 --seed 1000 --env obs_mode=state --run seed$S --out evals/$run.json "${res[@]}" \
    > logs/$run.eval 2>&1
  log "scored"
fi
