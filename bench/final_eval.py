"""The held-out final evaluation of a bench folder's finished runs, now, while other runs go on.

``helios-sb3 bench`` evaluates the final zips (``--final-episodes``, 50 a mode) once every run of its
grid has finished; a grid that takes several sessions has seeds done long before. This evaluates
the runs whose final zip holds the folder's budget with the bench's own function and episodes
(:func:`sb3_helios.benchmark.final.evaluate_finals`: episode i seeded ``FINAL_SEED + i``, both
policy modes), writing ``final_evaluations.csv`` in the folder; the bench keeps those rows when it
reaches its own final evaluation, and ``--report-only`` shows them. Runs still training are skipped.

    python bench/final_eval.py ~/helios-runs/bench_mixed_helios --methods helios --seeds 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_helios.benchmark.final import DEFAULT_FINAL_EPISODES, FINAL_CSV, evaluate_finals
from sb3_helios.benchmark.jobs import final_zip_steps, run_dir_of
from sb3_helios.benchmark.settings import read_settings, recorded_env_id
from sb3_helios.training.envs import default_env_kwargs
from sb3_helios.training.hyperparams import read_yaml


def finished_runs(
    out: Path, settings: dict, methods: list[str] | None, seeds: list[int] | None
) -> list[tuple[str, int, Path]]:
    """``(method, seed, final zip)`` of every run of the folder whose final zip holds its budget."""
    env_id = recorded_env_id(settings)
    runs = []
    for method in methods or settings["methods"]:
        for seed in seeds if seeds is not None else settings["seeds"]:
            run_dir = run_dir_of(out / "runs" / method / f"seed_{seed}", method, env_id)
            args_path = run_dir / env_id / "args.yml"
            horizon = int(read_yaml(args_path, "run arguments").get("skill_horizon", 1)) if args_path.is_file() else 1
            steps = final_zip_steps(run_dir, env_id) if run_dir.is_dir() else None  # agent steps: skills of `horizon`
            budget = int(settings["n_timesteps"])
            if steps is not None and steps >= budget // horizon:
                runs.append((method, int(seed), run_dir / f"{env_id}.zip"))
            else:
                print(f"{method} seed {seed}: not finished ({(steps or 0) * horizon} of {budget} env steps); skipped")
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="a bench folder (its bench.yml gives the env, tasks and budget)")
    parser.add_argument("--methods", nargs="+", default=None, help="default: the folder's")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default: the folder's")
    parser.add_argument("--episodes", type=int, default=DEFAULT_FINAL_EPISODES, help="episodes per policy mode")
    args = parser.parse_args()
    settings = read_settings(args.out)
    if not settings:
        raise SystemExit(f"error: {args.out} has no bench.yml; give a bench folder")
    env_id = recorded_env_id(settings)
    eval_kwargs = default_env_kwargs(settings.get("eval_tasks"), settings.get("env_kwargs"), env_id)
    runs = finished_runs(args.out, settings, args.methods, args.seeds)
    rows = evaluate_finals(args.out / FINAL_CSV, runs, eval_kwargs, args.episodes, env_id)
    print(f"{args.out / FINAL_CSV}: {len(rows)} row(s)")


if __name__ == "__main__":
    main()
