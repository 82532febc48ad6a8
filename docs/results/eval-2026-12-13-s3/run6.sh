#!/bin/bash
# Session 6: all twelve rows at one commit on a faster VM (book Rizon 4 AV ran first, by hand).
# Run from a clone at a fixed commit (SRC) so that work on /work/main cannot change a running batch.
SRC=${SRC:-/work/evalsrc}
cd $SRC
export PYTHONPATH=$SRC
rows=("pour flexiv_rizon4 av" "pour flexiv_rizon4 fixed" "book ur5 av"
      "pour ur5 av" "pour ur5 fixed" "book ur5 fixed" "book flexiv_rizon4 fixed"
      "bread ur5 av" "bread flexiv_rizon4 av" "bread ur5 fixed" "bread flexiv_rizon4 fixed")
port=${PORT:-36100}
for row in "${rows[@]}"; do
  set -- $row
  name="$1_$2_$3"; flag=""; [ "$3" = fixed ] && flag="--no-active-vision"
  echo "$name start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> ${OUT:-/work/evals6}/progress.txt
  /work/main/.venv/bin/python -m agrt.cli eval --task $1 --robot $2 --episodes 20 --seed 100 $flag --out ${OUT:-/work/evals6}/$name \
      --base-port $port > ${OUT:-/work/evals6}/$name.log 2>&1
  echo "$name done rc=$? $(date +%H:%M:%S)" >> ${OUT:-/work/evals6}/progress.txt
  port=$((port + 100))
done
