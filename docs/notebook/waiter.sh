#!/usr/bin/env bash
# keeps the queue workers running on the cores the experiment leaves: two without it, one beside it.
# The three-task tuning queue (mw3) first, then the ablation row (abl), then the field's-curves queue.
# The experiment (`compenv experiment cpu-300k`, one job at a time, resuming its jobs from their
# checkpoints) is started once, when the tuning queue's MT-SAC run has been scored; each of its
# training jobs that is done gets a line in the scoring queue (E/score: fresh episodes), which goes
# before the field's curves.
cd /work/scratch/s14
A=/work/scratch/s11/abl; F=/work/scratch/s14/field; E=/work/scratch/s15; C=/work/scratch/s15/score
queue_scorings() {  # a line for each finished training job not queued before
  local d; touch $C/queued.txt
  for d in $E/exp/jobs/train/*/; do
    d=${d%/}; [ -f $d/DONE.json ] || continue
    grep -qxF "$d" $C/queued.txt && continue
    echo "$d" >> $C/queued.txt; flock $C/pending.lock bash -c "echo '$d' >> $C/pending.txt"
  done
}
workers() { local n=0 p; for p in $(pgrep -f "bash ./worker.sh"); do readlink /proc/$p/cwd >/dev/null 2>&1 && n=$((n+1)); done; echo $n; }
started=0
while true; do
  queue_scorings
  if [ $started = 0 ] && [ -f mw3/evals/mt-s1.json ]; then
    (cd $E/wt && PYTHONPATH=$E/wt OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 nohup /work/main/.venv/bin/compenv \
       experiment cpu-300k --out $E/exp --cpus 1 >> $E/experiment.log 2>&1 &)
    echo "$(date -u +%FT%T) started the experiment" >> $E/experiment.log; started=1; sleep 30
  fi
  slots=2; pgrep -f "compenv experiment" >/dev/null && slots=1
  if [ "$(workers)" -lt $slots ]; then
    if [ -s mw3/pending.txt ]; then q=/work/scratch/s14/mw3; elif [ -s $A/pending.txt ]; then q=$A
    elif [ -s $C/pending.txt ]; then q=$C; elif [ -s $F/pending.txt ]; then q=$F; else sleep 30; continue; fi
    (cd $q && nohup ./worker.sh >> w.out 2>&1 &)
    echo "$(date -u +%FT%T) started a worker in $q" >> $q/queue.log
    sleep 60
  fi
  sleep 30
done
