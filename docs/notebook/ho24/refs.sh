#!/usr/bin/env bash
cd /work/scratch/s9/ho24
for D in 12 13 15; do
  PYTHONPATH=/work/scratch/s9/wa67 OMP_NUM_THREADS=1 /work/main/.venv/bin/compenv references --split synthetic --episodes 5 --seed 0 \
    --env process_seed=$D --env "process_config={action_strength: 2.0, action_binding: 0.8}" --out refs/tmp$D > logs/refs$D 2>&1 && mv refs/tmp$D refs/draw$D
done
