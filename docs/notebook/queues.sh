#!/usr/bin/env bash
# Restart the long runs of 2026-12-25 after a session's end: put back the lines of every run that has
# not been scored, in each queue's pending.txt (in the queue's own order), then start the waiter that
# keeps the workers running (the three-task tuning queue first, then the recipe ablation's row, then the
# field's curves) on the cores the `cpu-300k` experiment leaves, and resumes that experiment on one core
# (its jobs resume from their checkpoints) once the tuning queue's second run is done. Each job.sh
# resumes a run folder from its last checkpoint. Run it once per session:
#   bash docs/notebook/queues.sh        (from the checkout; the queues live in /work/scratch)
set -euo pipefail
S=/work/scratch/s14; A=/work/scratch/s11/abl
if pgrep -f "bash ./waiter.sh" >/dev/null || pgrep -f "bash ./worker.sh" >/dev/null || pgrep -f "compenv experiment" >/dev/null; then
  echo "a waiter, worker or experiment is running already; nothing done" >&2; exit 1
fi
requeue() {  # QUEUE EVAL_OF_LINE LINE...: the lines whose evaluation file is missing, in order
  local q=$1 f=$2; shift 2; local out=()
  for line in "$@"; do [ -f "$q/evals/$($f $line).json" ] || out+=("$line"); done
  if [ ${#out[@]} -gt 0 ]; then printf '%s\n' "${out[@]}" > "$q/pending.txt"; else : > "$q/pending.txt"; fi
}
mw3_run() { if [ "$1" = wm3c ]; then echo "wm3c-s$2"; else echo "mt-s$2"; fi; }
abl_run() { echo "$1"; }
field_run() { echo "$1-$2-s$3"; }
requeue $S/mw3 mw3_run "wm3c 1" "mtsac 1"
requeue $A abl_run "e10 actor_entropy=1e-3"
lines=(); for s in 25 26 27; do for t in door-close button-press; do for a in wm3c dv3; do lines+=("$a $t $s"); done; done; done
requeue $S/field field_run "${lines[@]}"
# the scoring queue of the experiment's finished training jobs: rebuilt by the waiter from the jobs'
# DONE.json (a job already scored is skipped by its score.sh)
rm -f /work/scratch/s15/score/pending.txt /work/scratch/s15/score/queued.txt
for q in $S/mw3 $A $S/field; do echo "$q: $(wc -l < $q/pending.txt) pending"; done
cp "$(dirname "$0")/waiter.sh" $S/waiter.sh
(cd $S && nohup ./waiter.sh > waiter.out 2>&1 &)
echo "waiter started (it starts the experiment once the tuning queue's MT-SAC run is scored)"
