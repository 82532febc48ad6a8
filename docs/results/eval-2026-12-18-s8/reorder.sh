#!/bin/bash
while ! grep -q "bread_ur5_av done" /work/evals8/progress.txt; do sleep 1; done
pkill -f "/work/run7.sh"; sleep 0.5; pkill -f "agrt.cli eval --task bread --robot flexiv_rizon4"; sleep 5
pkill -9 -f "evals8/bread_flexiv_rizon4_av"; sleep 2
echo "reorder: killed bread_flexiv_rizon4_av at start $(date +%H:%M:%S)" >> /work/evals8/progress.txt
mv /work/evals8/bread_flexiv_rizon4_av /work/evals8/killed_bread_flexiv_rizon4_av 2>/dev/null
SRC=/work/evalsrc8 OUT=/work/evals8b PORT=45000 /work/run7.sh "book flexiv_rizon4 av"
SRC=/work/evalsrc8 OUT=/work/evals8 PORT=46000 /work/run7.sh "pour ur5 av" "pour flexiv_rizon4 av" "bread flexiv_rizon4 av" "book ur5 fixed" "book flexiv_rizon4 fixed"
