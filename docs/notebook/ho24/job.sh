#!/usr/bin/env bash
# one held-out run: 12k at 59387ad (the original command), copy, migrate, score; resume to 24k at a67ce23, score
set -euo pipefail
S=$1; D=$2
cd /work/scratch/s9/ho24
V=/work/main/.venv/bin
W59=/work/scratch/s9/w59; WA=/work/scratch/s9/wa67
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
ENVA=(--env process_seed=$D --env "process_config={action_strength: 2.0, action_binding: 0.8}")
SETS=(--set eval_every=6000 --set checkpoint_every=1200 --set train_ratio=128 --set imag_starts=0 --set critic_replay=0.3)
POL=(--policy actor= --policy "plan=?policy=plan&plan_horizon=6&plan_value=false")
run=ho-d$D-s$S; cp24=ho24-d$D-s$S
log() { echo "$(date -u +%FT%T) s$S d$D $*" >> queue.log; }
while [ ! -f refs/draw$D/references.json ]; do sleep 20; done
if [ ! -f done/$run.12 ]; then
  log "train 12k start"
  res=(); [ -f $run/run.json ] && res=(--resume)
  PYTHONPATH=$W59 $V/wm3c train --split synthetic --preset control --steps 12000 --seed $S "${ENVA[@]}" "${SETS[@]}" \
    --compile on --threads 1 --out $run "${res[@]}" > logs/$run.train12 2>&1
  mkdir -p done; touch done/$run.12; log "train 12k done"
fi
if [ ! -f done/$cp24.mig ]; then
  rm -rf $cp24; cp -r $run $cp24
  PYTHONPATH=$WA $V/wm3c migrate $cp24 > logs/$cp24.migrate 2>&1
  touch done/$cp24.mig; log "migrated"
fi
if [ ! -f rows12/d$D-s$S.csv ]; then
  mkdir -p rows12; rm -rf evals12/d$D-s$S
  PYTHONPATH=$WA $V/python score_heldout.py --refs refs/draw$D --run $cp24 --seed $S --draw $D "${POL[@]}" --constant \
    --reports evals12/d$D-s$S --out rows12/d$D-s$S.csv > logs/$cp24.score12 2>&1
  log "scored 12k"
fi
if [ ! -f done/$cp24.24 ]; then
  log "resume 24k start"
  PYTHONPATH=$WA $V/wm3c train --split synthetic --preset control --steps 24000 --seed $S "${ENVA[@]}" "${SETS[@]}" \
    --compile on --threads 1 --out $cp24 --resume > logs/$cp24.train24 2>&1
  touch done/$cp24.24; log "train 24k done"
fi
if [ ! -f rows24/d$D-s$S.csv ]; then
  mkdir -p rows24; rm -rf evals24/d$D-s$S
  PYTHONPATH=$WA $V/python score_heldout.py --refs refs/draw$D --run $cp24 --seed $S --draw $D "${POL[@]}" --constant \
    --reports evals24/d$D-s$S --out rows24/d$D-s$S.csv > logs/$cp24.score24 2>&1
  log "scored 24k"
fi
