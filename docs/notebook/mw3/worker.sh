#!/usr/bin/env bash
cd /work/scratch/s11/mw3
while true; do
  line=$(flock pending.lock bash -c 'l=$(head -1 pending.txt); [ -n "$l" ] && sed -i 1d pending.txt; echo "$l"')
  [ -z "$line" ] && exit 0
  bash ./job.sh $line || echo "$(date -u +%FT%T) FAILED $line" >> queue.log
done
