#!/bin/bash
# Session 4: with the stall-resume fix and the margin on the braking-point guard, the rows the
# criteria hinge on first (Rizon pour: collisions; Rizon book: >= 80 % stage 3), then the rest.
# Run from a clone at a fixed commit (SRC) so that work on /work/main cannot change a running batch.
SRC=${SRC:-/work/evalsrc}
cd $SRC
export PYTHONPATH=$SRC
rows=("pour flexiv_rizon4 av" "pour flexiv_rizon4 fixed" "book flexiv_rizon4 av" "book ur5 av"
      "pour ur5 av" "pour ur5 fixed" "book ur5 fixed" "book flexiv_rizon4 fixed"
      "bread ur5 av" "bread flexiv_rizon4 av" "bread ur5 fixed" "bread flexiv_rizon4 fixed")
port=33000
for row in "${rows[@]}"; do
  set -- $row
  name="$1_$2_$3"; flag=""; [ "$3" = fixed ] && flag="--no-active-vision"
  echo "$name start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> /work/evals4/progress.txt
  /work/main/.venv/bin/python -m agrt.cli eval --task $1 --robot $2 --episodes 20 --seed 100 $flag --out /work/evals4/$name \
      --base-port $port > /work/evals4/$name.log 2>&1
  echo "$name done rc=$? $(date +%H:%M:%S)" >> /work/evals4/progress.txt
  port=$((port + 100))
done
