#!/usr/bin/env bash
# keeps two queue workers running: the three-task queue (mw3) first, then the ablation row (abl),
# then the field's-curves queue
cd /work/scratch/s14
A=/work/scratch/s11/abl
count() { n=0; for p in $(pgrep -f "bash ./worker.sh"); do readlink /proc/$p/cwd >/dev/null 2>&1 && n=$((n+1)); done; echo $n; }
while [ -s mw3/pending.txt ] || [ -s $A/pending.txt ] || [ -s field/pending.txt ]; do
  if [ "$(count)" -lt 2 ]; then
    if [ -s mw3/pending.txt ]; then q=/work/scratch/s14/mw3; elif [ -s $A/pending.txt ]; then q=$A; else q=/work/scratch/s14/field; fi
    (cd $q && nohup ./worker.sh >> w.out 2>&1 &)
    echo "$(date -u +%FT%T) started a worker in $q" >> $q/queue.log
    sleep 60
  fi
  sleep 30
done
