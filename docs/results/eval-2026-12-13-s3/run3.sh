#!/bin/bash
# After merging the braking-point guard and the 8 ms ramp horizon: the Rizon pour again.
cd /work/main
echo "guard start $(date +%H:%M:%S) commit $(git rev-parse --short HEAD)" >> /work/evals3/progress.txt
.venv/bin/agrt eval --task pour --robot flexiv_rizon4 --episodes 20 --seed 100 --out /work/evals3/pour_rizon_av_guard --base-port 32000 > /work/evals3/pour_rizon_av_guard.log 2>&1
echo "pour_rizon_av_guard done $(date +%H:%M:%S)" >> /work/evals3/progress.txt
