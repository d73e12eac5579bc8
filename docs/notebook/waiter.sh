#!/usr/bin/env bash
# keeps two queue workers running: the three-task tuning queue (mw3) first, then the ablation row
# (abl); after those, the three-task held-out queue (mw3ho) and the field's-curves queue share the
# two cores, a new worker going to whichever of the two with lines has fewer workers running
cd /work/scratch/s14
A=/work/scratch/s11/abl; H=/work/scratch/s15/mw3ho; F=/work/scratch/s14/field
workers_in() {  # how many running workers have QUEUE as their folder (all queues when none is given)
  local n=0 p
  for p in $(pgrep -f "bash ./worker.sh"); do
    d=$(readlink /proc/$p/cwd 2>/dev/null) || continue
    { [ -z "${1:-}" ] || [ "$d" = "$1" ]; } && n=$((n+1))
  done; echo $n
}
while [ -s mw3/pending.txt ] || [ -s $A/pending.txt ] || [ -s $H/pending.txt ] || [ -s $F/pending.txt ]; do
  if [ "$(workers_in)" -lt 2 ]; then
    if [ -s mw3/pending.txt ]; then q=/work/scratch/s14/mw3; elif [ -s $A/pending.txt ]; then q=$A
    elif [ ! -s $F/pending.txt ]; then q=$H; elif [ ! -s $H/pending.txt ]; then q=$F
    elif [ "$(workers_in $H)" -le "$(workers_in $F)" ]; then q=$H; else q=$F; fi
    (cd $q && nohup ./worker.sh >> w.out 2>&1 &)
    echo "$(date -u +%FT%T) started a worker in $q" >> $q/queue.log
    sleep 60
  fi
  sleep 30
done
