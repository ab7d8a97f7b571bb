"""The held-out final evaluation: each finished run's final zip, both policy modes, on episodes no curve point used.

A learning curve's points are 10 episodes each, seeded :data:`~sb3_helios.training.evaluation.EVAL_SEED`
+ i, the same at every point; a final score read off the last point is then 10 episodes the
curve already saw. Here the final zip of each run plays ``episodes`` (default 50) more episodes per
mode, episode i seeded :data:`FINAL_SEED` + i, away from every curve episode and training seed.
The rows go to ``final_evaluations.csv`` beside ``evaluations.csv`` (one row per run and mode,
rewritten atomically after each run, so an interrupted evaluation keeps its finished runs), and
:func:`final_table` sets their mean over seeds beside the mean of each seed's last 5 curve points.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_helios.common.io import atomic_write_csv
from sb3_helios.training.evaluation import EVAL_SEED, MODES, evaluate_episodes, make_eval_env

#: Episode i of the final evaluation is seeded FINAL_SEED + i: none of the curve's episodes (EVAL_SEED + i).
FINAL_SEED = EVAL_SEED + 1_000_000
#: Episodes per run and policy mode.
DEFAULT_FINAL_EPISODES = 50
#: The final evaluation's file in a bench folder.
FINAL_CSV = "final_evaluations.csv"
#: Curve points averaged for the "last points" figure beside the final one.
LAST_POINTS = 5
FINAL_FIELDS = ("method", "seed", "mode", "env_steps", "episodes", "first_seed", "mean_subtasks", "std_subtasks",
                "success_rate", "mean_return", "n_tasks", "task_rates")  # fmt: skip


def read_final_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a ``final_evaluations.csv`` ([] without one), numbers parsed."""
    import csv

    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    ints, floats = ("seed", "env_steps", "episodes", "first_seed", "n_tasks"), ("mean_subtasks", "std_subtasks",
                                                                                "success_rate", "mean_return")  # fmt: skip
    for row in rows:
        row.update({key: int(row[key]) for key in ints}, **{key: float(row[key]) for key in floats})
    return rows


def evaluate_final_zip(
    zip_path: str | os.PathLike,
    env_kwargs: Mapping[str, Any],
    episodes: int = DEFAULT_FINAL_EPISODES,
    env_id: str | None = None,
    seed: int = FINAL_SEED,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """Both policy modes of one zip on ``episodes`` episodes (episode i seeded ``seed + i``): one row per mode."""
    from sb3_helios.evaluate import load_for_evaluation
    from sb3_helios.training.envs import env_domain

    model, family = load_for_evaluation(zip_path, device=device)
    tasks = list(env_domain(env_id).task_names(env_kwargs))
    env = make_eval_env(model, family, env_kwargs, env_id=env_id)
    rows = []
    try:
        for mode in MODES:
            result = evaluate_episodes(model, env, episodes, len(tasks), deterministic=mode == MODES[0], seed=seed)
            done = result.tasks_done(tasks)
            rows.append({
                "mode": mode, "env_steps": int(getattr(model, "num_env_steps", model.num_timesteps)),
                "episodes": int(episodes), "first_seed": int(seed), "mean_subtasks": result.mean_subtasks,
                "std_subtasks": result.std_subtasks, "success_rate": result.success_rate,
                "mean_return": float(result.returns.mean()), "n_tasks": len(tasks),
                "task_rates": json.dumps({t: float(done[:, j].mean()) for j, t in enumerate(tasks)}),
            })  # fmt: skip
    finally:
        env.close()
    return rows


def zip_env_steps(zip_path: str | os.PathLike) -> int:
    """The env steps a final zip holds, read without loading it (as :func:`evaluate_final_zip` records them)."""
    from sb3_helios.training.zips import zip_data

    data = zip_data(zip_path)
    return int(data.get("num_env_steps", data.get("num_timesteps", 0)))


def evaluate_finals(
    csv_path: str | os.PathLike,
    runs: Sequence[tuple[str, int, Path]],
    env_kwargs: Mapping[str, Any],
    episodes: int = DEFAULT_FINAL_EPISODES,
    env_id: str | None = None,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Evaluate each ``(method, seed, final zip)`` not yet in ``csv_path`` with these episodes; returns every row.

    A run already evaluated with the same number of episodes and first seed, at the env steps its final zip
    holds now, is kept as it is, so a second call (or one after an interruption) evaluates only what is
    missing; a run continued to a larger budget since is evaluated again.
    """
    rows = read_final_rows(csv_path)
    have = {
        (r["method"], r["seed"], r["env_steps"]) for r in rows if r["episodes"] == episodes and r["first_seed"] == FINAL_SEED
    }
    for method, seed, zip_path in runs:
        if (method, int(seed), zip_env_steps(zip_path)) in have:
            continue
        log(f"final evaluation: {method} seed {seed}, {episodes} episodes per mode from seed {FINAL_SEED} ...")
        new = [
            {"method": method, "seed": int(seed), **row} for row in evaluate_final_zip(zip_path, env_kwargs, episodes, env_id)
        ]
        rows = [r for r in rows if (r["method"], r["seed"]) != (method, int(seed))] + new
        rows.sort(key=lambda r: (r["method"], r["seed"], MODES.index(r["mode"])))
        atomic_write_csv(rows, csv_path, FINAL_FIELDS)
        log("  " + ", ".join(f"{r['mode']} {r['mean_subtasks']:.2f}" for r in new))
    return rows


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one value) over seeds."""
    array = np.asarray(values, dtype=np.float64)
    return float(array.mean()), float(array.std(ddof=1)) if len(array) > 1 else 0.0


def final_table(final_rows: Sequence[Mapping[str, Any]], curve_rows: Sequence[Mapping[str, Any]],
                last: int = LAST_POINTS) -> list[dict[str, Any]]:  # fmt: skip
    """Per method and mode: the held-out final score and the last-``last``-points mean, each mean ± std (ddof 1) over seeds.

    :param curve_rows: ``evaluations.csv`` rows (``method``, ``seed``, ``env_steps``, ``mode``, ``mean_subtasks``).
    """
    table = []
    for method in dict.fromkeys(r["method"] for r in final_rows):
        for mode in MODES:
            finals = {r["seed"]: r["mean_subtasks"] for r in final_rows if r["method"] == method and r["mode"] == mode}
            if not finals:
                continue
            lasts = []
            for seed in finals:
                points = sorted((r["env_steps"], r["mean_subtasks"]) for r in curve_rows
                                if r["method"] == method and int(r["seed"]) == seed and r["mode"] == mode)  # fmt: skip
                if points:
                    lasts.append(float(np.mean([value for _, value in points[-last:]])))
            episodes = {r["episodes"] for r in final_rows if r["method"] == method}
            table.append({"method": method, "mode": mode, "seeds": sorted(finals), "episodes": min(episodes),
                          "final": _mean_std(list(finals.values())), "last": _mean_std(lasts) if lasts else None})  # fmt: skip
    return table


def final_markdown(
    table: Sequence[Mapping[str, Any]], n_tasks: int, last: int = LAST_POINTS, success_only: bool = False
) -> list[str]:
    """The report's held-out final table (empty without rows); ``success_only``: a one-task env, scored in % of episodes."""
    if not table:
        return []
    unit = "success rate, %" if success_only else f"subtasks of {n_tasks}"
    scale, digits = (100.0, 0) if success_only else (1.0, 2)
    lines = [f"## Final scores on held-out episodes ({unit})", "",
             f"Each run's final zip, episodes seeded {FINAL_SEED:,} + i (no curve point used them), mean ± std over seeds "
             f"(ddof 1); beside it, each seed's mean over its last {last} curve points, then the same over seeds.", "",
             f"| method | mode | seeds | episodes per seed | held-out final | last {last} points |",
             "|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for row in table:
        final = f"{scale * row['final'][0]:.{digits}f} ± {scale * row['final'][1]:.{digits}f}"
        points = "–" if row["last"] is None else f"{scale * row['last'][0]:.{digits}f} ± {scale * row['last'][1]:.{digits}f}"
        lines.append(f"| {row['method']} | {row['mode']} | {len(row['seeds'])} | {row['episodes']} | {final} | {points} |")
    return lines + [""]
