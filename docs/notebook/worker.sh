#!/usr/bin/env bash
# A queue worker for the notebook's long runs: copied into a queue folder (beside its job.sh,
# pending.txt and pending.lock), it takes one line of pending.txt at a time, under the lock, and
# runs `job.sh LINE` until the file is empty. Two workers side by side share one queue.
cd "$(dirname "$0")"
while true; do
  line=$(flock pending.lock bash -c 'l=$(head -1 pending.txt); [ -n "$l" ] && sed -i 1d pending.txt; echo "$l"')
  [ -z "$line" ] && exit 0
  bash ./job.sh $line || echo "$(date -u +%FT%T) FAILED $line" >> queue.log
done
