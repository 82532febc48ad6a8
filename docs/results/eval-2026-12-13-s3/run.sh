#!/bin/bash
# Session-3 batch (issue 4), seed 100, 20 episodes each, one at a time.
cd /work/main
run() {  # task robot flag name
  .venv/bin/agrt eval --task $1 --robot $2 --episodes 20 --seed 100 $3 --out /work/evals3/$4 --base-port 32000 > /work/evals3/$4.log 2>&1
  echo "$4 done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
}
echo "start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" > /work/evals3/progress.txt
run pour flexiv_rizon4 "" pour_rizon_av
run pour flexiv_rizon4 --no-active-vision pour_rizon_fixed
run bread flexiv_rizon4 "" bread_rizon_av
run bread flexiv_rizon4 --no-active-vision bread_rizon_fixed
run bread ur5 "" bread_ur5_av
run bread ur5 --no-active-vision bread_ur5_fixed
run pour ur5 "" pour_ur5_av
run pour ur5 --no-active-vision pour_ur5_fixed
run book ur5 "" book_ur5_av
run book flexiv_rizon4 "" book_rizon_av
echo "all done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
