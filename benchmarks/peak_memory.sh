#!/usr/bin/env bash
# Peak memory of a command and every process it starts (e.g. the grid's worker processes):
# the summed proportional set size (PSS, shared pages counted once), sampled every 2 s.
#   bash benchmarks/peak_memory.sh dtguided reproduce --scale full --executor process
set -u
"$@" &
root=$!
peak=0
while kill -0 "$root" 2>/dev/null; do
  tree=$(ps -e -o pid=,ppid= | awk -v r="$root" '{p[$1]=$2} END {for (i in p) {j=i; while (j != "" && j != 0 && j != r) j=p[j]; if (j == r) print i}}')
  total=0
  for pid in $tree; do
    pss=$(awk '/^Pss:/ {print $2}' "/proc/$pid/smaps_rollup" 2>/dev/null)
    total=$((total + ${pss:-0}))
  done
  [ "$total" -gt "$peak" ] && peak=$total
  sleep 2
done
wait "$root"
status=$?
echo "peak memory (PSS, all processes): $((peak / 1024)) MB" >&2
exit $status
