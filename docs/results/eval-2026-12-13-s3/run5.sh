#!/bin/bash
# Session 5: the braking-path guard and the dry-run CPU budget; rows that the criteria hinge on first.
# Run from a clone at a fixed commit (SRC) so that work on /work/main cannot change a running batch.
SRC=${SRC:-/work/evalsrc}
cd $SRC
export PYTHONPATH=$SRC
rows=("pour flexiv_rizon4 av" "book flexiv_rizon4 av" "pour flexiv_rizon4 fixed" "book ur5 av"
      "pour ur5 av" "pour ur5 fixed" "book ur5 fixed" "book flexiv_rizon4 fixed"
      "bread ur5 av" "bread flexiv_rizon4 av" "bread ur5 fixed" "bread flexiv_rizon4 fixed")
port=${PORT:-35000}
for row in "${rows[@]}"; do
  set -- $row
  name="$1_$2_$3"; flag=""; [ "$3" = fixed ] && flag="--no-active-vision"
  echo "$name start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> /work/evals5/progress.txt
  /work/main/.venv/bin/python -m agrt.cli eval --task $1 --robot $2 --episodes 20 --seed 100 $flag --out /work/evals5/$name \
      --base-port $port > /work/evals5/$name.log 2>&1
  echo "$name done rc=$? $(date +%H:%M:%S)" >> /work/evals5/progress.txt
  port=$((port + 100))
done
