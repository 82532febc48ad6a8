#!/bin/bash
# Session 6: the task suite at one commit on a 2-core VM of normal speed, one `agrt eval` at a
# time and nothing else running. Run from a clone at a fixed commit (SRC) so that work on the
# main checkout cannot change a running batch; OUT collects the reports.
SRC=${SRC:-/work/evalsrc}
OUT=${OUT:-/work/evals6e}
PY=${PY:-/work/main/.venv/bin/python}
cd $SRC
export PYTHONPATH=$SRC
rows=("book ur5 av" "book flexiv_rizon4 av" "pour flexiv_rizon4 av" "pour ur5 av" "bread ur5 av" "bread flexiv_rizon4 av"
      "book ur5 fixed" "book flexiv_rizon4 fixed" "pour ur5 fixed" "pour flexiv_rizon4 fixed" "bread ur5 fixed" "bread flexiv_rizon4 fixed")
port=${PORT:-40000}
mkdir -p $OUT
for row in "${rows[@]}"; do
  set -- $row
  name="$1_$2_$3"; flag=""; [ "$3" = fixed ] && flag="--no-active-vision"
  echo "$name start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> $OUT/progress.txt
  $PY -m agrt.cli eval --task $1 --robot $2 --episodes 20 --seed 100 $flag --out $OUT/$name \
      --base-port $port > $OUT/$name.log 2>&1
  echo "$name done rc=$? $(date +%H:%M:%S)" >> $OUT/progress.txt
  port=$((port + 100))
done
