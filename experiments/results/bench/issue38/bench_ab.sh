#!/usr/bin/env bash
# Before (e688a99) and after (this checkout), alternated: before after after before, two tasks.
set -u
out=/tmp/bench_ab; mkdir -p $out
i=0
for side in before after after before; do
  i=$((i+1))
  dir=$([ $side = before ] && echo /work/bench-before || echo /work/main)
  for task in HalfCheetah-v5 Hopper-v5; do
    (cd $dir && RAY_ADDRESS=local .venv/bin/meps-dist bench --task $task --workers 2 --iterations 12 --seconds 3 --stretches 2 --json $out/${task}_${side}_$i.json > $out/${task}_${side}_$i.log 2>&1)
    echo "$side $i $task: $(grep -E "^\| $task" $out/${task}_${side}_$i.log | head -1)"
  done
done
