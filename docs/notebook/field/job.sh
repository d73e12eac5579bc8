#!/usr/bin/env bash
# one single-task run of the field's-curves comparison (2026-12-25-field-curves.md): AGENT (wm3c|dv3) TASK SEED.
# Trains the `state` preset (dv3: with factorized=false, the DreamerV3-like baseline) on one
# Meta-World task from state to 100,000 env steps (resuming a run folder that is there; periodic
# evaluations every 10,000 steps, 5 episodes), then scores the final checkpoint on fresh episodes
# (20, evaluation seed 1000); each step is skipped when its output is there.
set -euo pipefail
A=$1; T=$2; S=$3
Q=/work/scratch/s14/field; W=/work/scratch/s14/wt2; V=/work/main/.venv/bin
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
run=$A-$T-s$S
log() { echo "$(date -u +%FT%T) $run $*" >> queue.log; }
sets=(--set eval_every=10000 --set checkpoint_every=5000)
[ "$A" = dv3 ] && sets+=(--set factorized=false)
mkdir -p logs done evals
if [ ! -f done/$run.train ]; then
  log "train start"
  res=(); [ -d $run ] && [ -n "$(ls -A $run 2>/dev/null)" ] && res=(--resume)
  $V/wm3c train --split wm3c --tasks $T --preset state --env obs_mode=state --seed $S --steps 100000 \
    "${sets[@]}" --compile on --threads 1 --out $run "${res[@]}" >> logs/$run.train 2>&1
  touch done/$run.train; log "train done"
fi
if [ ! -f evals/$run.json ]; then
  res=(); [ -f evals/$run.episodes.jsonl ] && res=(--resume)
  $V/compenv eval --agent wm3c:$run --split wm3c --phase train --tasks $T \
    --episodes 20 --seed 1000 --env obs_mode=state --run seed$S --out evals/$run.json "${res[@]}" \
    > logs/$run.eval 2>&1
  log "scored"
fi
