#!/bin/bash
# The bench's first evaluation (before RL) of helios seed 0 on the 100-epoch kitchen prior, with the code of COMMIT:
#   bench/checks/step0_at_commit.sh fa52eb4    (prints "COMMIT deterministic,X stochastic,Y")
root=$(cd "$(dirname "$0")/../.." && pwd)
c=$1; d=/tmp/bis/$c; rm -rf $d; mkdir -p $d/code
cd $root && git archive $c sb3_helios zoo_configs cli.py | tar -x -C $d/code
cd $d && (PYTHONPATH=$d/code nice -n 5 helios-sb3 bench --out $d/run --methods helios --seeds 0 -n 300000 --workers 1 --prior-helios $root/bench/results/prior_helios_e100/skill_model.pt --dataset helios/kitchen-scripted-v2 --num-threads 1 > $d/log 2>&1 &)
for i in $(seq 600); do
  f=$(find $d/run -name evaluations.csv 2>/dev/null | head -1)
  if [ -n "$f" ] && [ $(wc -l < $f) -ge 3 ]; then break; fi; sleep 2; done
pkill -f "out $d/run"; sleep 1; pkill -f "$d/code"
echo "$c $(sed -n 2,3p $f | cut -d, -f4,5 | tr '\n' ' ')"
