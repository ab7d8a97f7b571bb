"""The held-out final evaluation of a bench folder's finished runs, now, while other runs go on.

``helios-sb3 bench`` evaluates the final zips (``--final-episodes``, 50 a mode) once every run of its
grid has finished; a grid that takes several sessions has seeds done long before. This evaluates
the runs whose final zip holds the folder's budget with the bench's own function and episodes
(:func:`sb3_helios.benchmark.final.evaluate_finals`: episode i seeded ``FINAL_SEED + i``, both
policy modes), writing ``final_evaluations.csv`` in the folder; the bench keeps those rows when it
reaches its own final evaluation (at the same env steps), and ``--report-only`` shows them. Runs still
training are skipped. Not while the bench's own final evaluation runs: both rewrite the same file.

    python bench/final_eval.py ~/helios-runs/bench_mixed_helios --methods helios --seeds 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_helios.benchmark.final import DEFAULT_FINAL_EPISODES, FINAL_CSV, evaluate_finals
from sb3_helios.benchmark.jobs import final_zip_steps, run_dir_of, run_folder_state
from sb3_helios.benchmark.settings import read_settings, recorded_env_id, recorded_eval_kwargs


def finished_runs(
    out: Path, settings: dict, methods: list[str] | None, seeds: list[int] | None
) -> list[tuple[str, int, Path]]:
    """``(method, seed, final zip)`` of every run of the folder the bench calls done (its final zip holds the budget)."""
    env_id, budget = recorded_env_id(settings), int(settings["n_timesteps"])
    runs = []
    for method in methods or settings["methods"]:
        for seed in seeds if seeds is not None else settings["seeds"]:
            run_dir = run_dir_of(out / "runs" / method / f"seed_{seed}", method, env_id)
            if run_folder_state(run_dir, env_id, budget) == "done":
                runs.append((method, int(seed), run_dir / f"{env_id}.zip"))
            else:
                skills = final_zip_steps(run_dir, env_id) if run_dir.is_dir() else None
                print(
                    f"{method} seed {seed}: not finished (final zip: {skills or 0} agent steps; budget {budget} env steps); skipped"
                )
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
    if args.episodes < 1:
        raise SystemExit(f"error: --episodes must be >= 1, got {args.episodes}")
    runs = finished_runs(args.out, settings, args.methods, args.seeds)
    rows = evaluate_finals(
        args.out / FINAL_CSV, runs, recorded_eval_kwargs(settings), args.episodes, recorded_env_id(settings)
    )
    print(f"{args.out / FINAL_CSV}: {len(rows)} row(s)")


if __name__ == "__main__":
    main()
