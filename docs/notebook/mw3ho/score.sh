#!/usr/bin/env bash
# one scoring of the three-task held-out test (2026-12-25-metaworld-three-tasks-heldout.md): JOB_FOLDER,
# a finished training job of experiments/cpu-300k.yaml (jobs/train/<agent>-s<seed>-<digest>). Scores
# its final checkpoint on fresh episodes (20 a task, evaluation seed 1000) into evals/<agent>-s<seed>.json
# of the queue folder, resuming a half-written one; skipped when that file is there.
set -euo pipefail
J=$1
read -r name kind seed < <(python3 -c "import json,sys; j=json.load(open(sys.argv[1]))
print(f\"{j['agent']}-s{j['seed']} {j['config']['kind']} {j['seed']}\")" "$J/job.json")
Q=/work/scratch/s15/score; W=/work/scratch/s15/wt; V=/work/main/.venv/bin
cd $Q
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$W
mkdir -p logs evals
[ -f evals/$name.json ] && exit 0
res=(); [ -f evals/$name.episodes.jsonl ] && res=(--resume)
echo "$(date -u +%FT%T) $name scoring" >> queue.log
$V/compenv eval --agent $kind:$J/run --split wm3c --phase train --tasks button-press,door-close,drawer-open \
  --episodes 20 --seed 1000 --env obs_mode=state --run seed$seed --out evals/$name.json "${res[@]}" \
  > logs/$name.eval 2>&1
echo "$(date -u +%FT%T) $name scored" >> queue.log
