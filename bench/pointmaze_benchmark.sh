#!/bin/bash
# The PointMaze benchmark on one core, in two bench folders merged for the report by bench/merge_bench.py:
#   bench/pointmaze_benchmark.sh         collects helios/pointmaze-large-v0 if missing, pretrains the helios and
#                                        the spirl prior (100 epochs, zoo_configs/pretrain/pointmaze*.yml) into
#                                        ~/helios-runs/prior_maze_<method>, then benches helios and spirl
#                                        (3 seeds x 500k env steps, the far-corner target) into ~/helios-runs/bench_maze
#   bench/pointmaze_benchmark.sh sac     benches sac (no prior, no data) into ~/helios-runs/bench_maze_sac, at once
# sac makes one update per 10 env steps (train_freq 10), as many as the skill methods make, as the kitchen's
# baselines do (bench/results/bench280_others/): the reference's one per env step costs ~5 h a run here.
# Every step resumes: the same command again continues where it stopped. Run from a frozen copy of the code
# (~/helios-code/current, made by `git archive HEAD sb3_helios zoo_configs cli.py | tar -x -C ~/helios-code/current`)
# so edits in the work tree cannot reach it.
set -eu
cd ~/helios-runs  # the long runs live outside the work tree
export PYTHONPATH=$HOME/helios-code/current
env_id=PointMaze_Large-v3
common=(--env $env_id --seeds 0 1 2 -n 500000 --workers 1 --num-threads 1)
if [ "${1:-}" = sac ]; then
    exec helios-sb3 bench --out ~/helios-runs/bench_maze_sac --methods sac "${common[@]}" -params sac.train_freq:10
fi
[ -f "${MINARI_DATASETS_PATH:-$HOME/.minari/datasets}/helios/pointmaze-large-v0/data/metadata.json" ] \
    || helios-sb3 collect --env $env_id --seed 0 --workers 1
for method in helios spirl; do
    out=prior_maze_${method}
    config=$([ $method = helios ] && echo pointmaze || echo pointmaze_spirl)
    if [ -f $out/checkpoint.pt ]; then  # continue it; a finished run is refused as such, and left as it is
        set +e; helios-sb3 pretrain --out $out --resume --threads 1 --no-progress 2>&1 | tee $out.resume.log
        rc=${PIPESTATUS[0]}; set -e
        if [ $rc -ne 0 ] && ! grep -q "already finished" $out.resume.log; then exit $rc; fi
    else
        helios-sb3 pretrain --env $env_id --dataset helios/pointmaze-large-v0 --config $config --out $out \
            --threads 1 --no-progress
    fi
done
exec helios-sb3 bench --out ~/helios-runs/bench_maze --methods helios spirl "${common[@]}" \
    --prior-helios prior_maze_helios/skill_model.pt --prior-spirl prior_maze_spirl/skill_model.pt \
    --dataset helios/pointmaze-large-v0
