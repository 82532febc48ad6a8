#!/bin/bash
# The task-suite evaluation batch (issue 4): one agrt eval per (task, robot, variant).
cd /work/main
run() {  # task robot episodes flag name
  .venv/bin/agrt eval --task $1 --robot $2 --episodes $3 --seed 100 $4 --out /work/evals/$5 --base-port 32000 > /work/evals/$5.log 2>&1
  echo "$5 done $(date +%H:%M:%S)" >> /work/evals/progress.txt
}
run book ur5 20 "" book_ur5_av
run book ur5 20 --no-active-vision book_ur5_fixed
run bread ur5 10 "" bread_ur5_av
run bread ur5 10 --no-active-vision bread_ur5_fixed
run pour ur5 10 "" pour_ur5_av
run pour ur5 10 --no-active-vision pour_ur5_fixed
run book flexiv_rizon4 20 "" book_rizon_av
run book flexiv_rizon4 20 --no-active-vision book_rizon_fixed
