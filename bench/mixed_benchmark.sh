#!/bin/bash
# The kitchen-mixed benchmark, one bench folder per method (merged for the report by bench/merge_bench.py):
#   bench/mixed_benchmark.sh helios 1     (method, worker processes)
# 5 seeds x 500k env steps on helios/kitchen-mixed-v0 and its 100-epoch prior in ~/helios-runs/prior_mixed_<method>,
# run from a frozen copy of the code (~/helios-code/current, made by
# `git archive HEAD sb3_helios zoo_configs cli.py | tar -x -C ~/helios-code/current`) so edits in the work tree
# cannot reach its workers. Waits for the prior's skill_model.pt; the same command again resumes.
set -u
method=$1; workers=${2:-1}
cd ~/helios-runs  # the long runs live outside the work tree
while [ ! -f prior_mixed_${method}/skill_model.pt ]; do sleep 30; done
export PYTHONPATH=$HOME/helios-code/current
exec helios-sb3 bench --out ~/helios-runs/bench_mixed_${method} --methods ${method} --seeds 0 1 2 3 4 -n 500000 \
    --workers ${workers} --prior-${method} ~/helios-runs/prior_mixed_${method}/skill_model.pt \
    --dataset helios/kitchen-mixed-v0 --num-threads 1
