#!/bin/bash
# Session 7: rows at one commit, one `agrt eval` at a time (see docs/results/.../run7.sh)
SRC=${SRC:-/work/evalsrc}
OUT=${OUT:-/work/evals7}
PY=${PY:-/work/main/.venv/bin/python}
cd $SRC
export PYTHONPATH=$SRC
port=${PORT:-41000}
mkdir -p $OUT
for row in "$@"; do
  set -- $row
  name="$1_$2_$3"; flag=""; [ "$3" = fixed ] && flag="--no-active-vision"
  echo "$name start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> $OUT/progress.txt
  $PY -m agrt.cli eval --task $1 --robot $2 --episodes 20 --seed 100 $flag --out $OUT/$name \
      --base-port $port > $OUT/$name.log 2>&1
  echo "$name done rc=$? $(date +%H:%M:%S)" >> $OUT/progress.txt
  port=$((port + 100))
done
