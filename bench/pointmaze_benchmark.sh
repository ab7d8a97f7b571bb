#!/bin/bash
# The PointMaze benchmark, one bench folder per method (merged for the report by bench/merge_bench.py), each on one core:
#   bench/pointmaze_benchmark.sh helios [SEED ...]   collects helios/pointmaze-large-v0 if missing, pretrains the
#                                                    helios prior (100 epochs, zoo_configs/pretrain/pointmaze.yml) into
#                                                    ~/helios-runs/prior_maze_helios (resuming its checkpoint), then
#                                                    benches helios into ~/helios-runs/bench_maze_helios
#   bench/pointmaze_benchmark.sh spirl [SEED ...]    the same for spirl (zoo_configs/pretrain/pointmaze_spirl.yml)
#   bench/pointmaze_benchmark.sh prior METHOD        only the prior of METHOD (helios or spirl)
#   bench/pointmaze_benchmark.sh sac [SEED ...]      benches sac (no prior, no data) into ~/helios-runs/bench_maze_sac
# Seeds 0 1 2 unless given, 500k env steps on the far-corner target. sac makes one update per 10 env steps
# (train_freq 10), as many as the skill methods make, as the kitchen's baselines do (bench/results/bench280_others/):
# the reference's one per env step costs ~5 h a run here. Every step resumes: the same command again continues where
# it stopped. Run from a frozen copy of the code (~/helios-code/current, made by
# `git archive HEAD sb3_helios zoo_configs cli.py | tar -x -C ~/helios-code/current`) so edits in the work tree cannot
# reach it.
set -eu
cd ~/helios-runs  # the long runs live outside the work tree
export PYTHONPATH=$HOME/helios-code/current
env_id=PointMaze_Large-v3
dataset=helios/pointmaze-large-v0
method=${1:?usage: pointmaze_benchmark.sh helios|spirl|sac [SEED ...] | prior helios|spirl}
shift
bench() {  # bench METHOD SEED... [more bench flags after --]
    local name=$1; shift
    local seeds=() ; while [ $# -gt 0 ] && [ "$1" != -- ]; do seeds+=("$1"); shift; done
    [ $# -gt 0 ] && shift
    [ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
    exec helios-sb3 bench --out ~/helios-runs/bench_maze_$name --methods $name --env $env_id --seeds "${seeds[@]}" \
        -n 500000 --workers 1 --num-threads 1 "$@"
}
prior() {  # prior METHOD: pretrain (or resume) ~/helios-runs/prior_maze_METHOD to its config's 100 epochs
    local name=$1 out=prior_maze_$1 config=pointmaze rc
    [ "$name" = spirl ] && config=pointmaze_spirl
    [ -f "${MINARI_DATASETS_PATH:-$HOME/.minari/datasets}/$dataset/data/metadata.json" ] \
        || helios-sb3 collect --env $env_id --seed 0 --workers 1
    if [ -f $out/checkpoint.pt ]; then  # continue it; a finished run is refused as such, and left as it is
        set +e; helios-sb3 pretrain --out $out --resume --threads 1 --no-progress 2>&1 | tee $out.resume.log
        rc=${PIPESTATUS[0]}; set -e
        if [ $rc -ne 0 ] && ! grep -q "already finished" $out.resume.log; then exit $rc; fi
    else
        helios-sb3 pretrain --env $env_id --dataset $dataset --config $config --out $out --threads 1 --no-progress
    fi
}
case $method in
    sac) bench sac "$@" -- -params sac.train_freq:10 ;;
    prior) prior "${1:?which prior: helios or spirl}" ;;
    helios | spirl) prior $method; bench $method "$@" -- --prior-$method prior_maze_$method/skill_model.pt --dataset $dataset ;;
    *) echo "pointmaze_benchmark.sh: unknown method $method (helios, spirl, sac or prior)" >&2; exit 2 ;;
esac
