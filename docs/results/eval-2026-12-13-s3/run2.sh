#!/bin/bash
# Continuation of run.sh (same code): waits for the running eval, then the rest.
while pgrep -f "agrt eval --task pour --robot flexiv_rizon4" > /dev/null; do sleep 2; done
echo "pour_rizon_fixed done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
cd /work/main
run() {  # task robot flag name
  .venv/bin/agrt eval --task $1 --robot $2 --episodes 20 --seed 100 $3 --out /work/evals3/$4 --base-port 32000 > /work/evals3/$4.log 2>&1
  echo "$4 done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
}
run bread flexiv_rizon4 "" bread_rizon_av
run bread flexiv_rizon4 --no-active-vision bread_rizon_fixed
run bread ur5 "" bread_ur5_av
run bread ur5 --no-active-vision bread_ur5_fixed
run pour ur5 "" pour_ur5_av
run pour ur5 --no-active-vision pour_ur5_fixed
run book ur5 "" book_ur5_av
echo "main-code batch done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
touch /work/evals3/MAIN_DONE
