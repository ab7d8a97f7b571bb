"""Zero-shot evaluation: the benchmark's trained policies on a task list they were not trained on.

Evaluates the final zip of every finished run of ``--methods`` in a bench folder on
``--tasks`` (default: the 4 training tasks plus slide cabinet, hinge cabinet and top burner,
which the default play data never does), deterministic and stochastic, ``--episodes`` each
(episode i seeded 1 000 000 + i, as the benchmark's evaluations), with episodes of
``--max-episode-steps`` (default 800: the benchmark's 450 steps for 4 tasks, scaled to 7).
Writes ``zero_shot_eval.{csv,md}`` to ``--out``: per run and mode the subtasks completed of
all tasks, of the training tasks and of the new ones, and how often each task was done.

    python bench/zero_shot_eval.py runs/bench_v2 --out bench/results/zero_shot_eval
"""

from __future__ import annotations

import argparse
import csv
import io
import time
import warnings
from pathlib import Path

import numpy as np
import torch

warnings.filterwarnings("ignore")

from sb3_helios.benchmark import EVAL_SEED, MODES, read_yaml, run_dir_of, run_finished  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.envs.kitchen import KITCHEN_ENV_ID, ZERO_SHOT_TASKS  # noqa: E402
from sb3_helios.evaluate import evaluate_model  # noqa: E402


def finished_runs(bench: Path, methods: list[str]) -> list[tuple[str, int, Path]]:
    """(method, seed, final zip) of every finished run of ``methods`` in the bench folder."""
    runs = []
    for method in methods:
        for folder in sorted((bench / "runs" / method).glob("seed_*"), key=lambda p: int(p.name[5:])):
            run_dir = run_dir_of(folder, method)
            if run_finished(run_dir):
                runs.append((method, int(folder.name[5:]), run_dir / f"{KITCHEN_ENV_ID}.zip"))
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bench", type=Path, help="a `helios-sb3 bench` folder")
    parser.add_argument("--methods", nargs="+", default=["helios", "spirl"])
    parser.add_argument("--tasks", nargs="+", default=list(ZERO_SHOT_TASKS))
    parser.add_argument("--max-episode-steps", type=int, default=800)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("bench/results/zero_shot_eval"))
    args = parser.parse_args()
    torch.set_num_threads(1)  # one core, as the benchmark's evaluations

    settings = read_yaml(args.bench / "bench.yml", "benchmark settings")
    trained_on = list(settings["tasks"])
    new_tasks = [t for t in args.tasks if t not in trained_on]
    runs = finished_runs(args.bench, args.methods)
    if not runs:
        raise SystemExit(f"no finished run of {args.methods} in {args.bench}")

    rows = []
    start = time.perf_counter()
    for method, seed, model_path in runs:
        for mode in MODES:
            report = evaluate_model(model_path, episodes=args.episodes, seed=EVAL_SEED, tasks=args.tasks,
                                    deterministic=mode == "deterministic", algo=method,
                                    env_kwargs={"max_episode_steps": args.max_episode_steps}, plot=False)  # fmt: skip
            done = [set(e.tasks_completed) for e in report.episodes]
            row = {
                "method": method, "seed": seed, "mode": mode, "episodes": len(done),
                "subtasks": float(np.mean([len(d) for d in done])),
                "trained_tasks": float(np.mean([len(d & set(trained_on)) for d in done])),
                "new_tasks": float(np.mean([len(d & set(new_tasks)) for d in done])),
                "success_rate": report.success_rate,
                **{f"rate:{t}": rate for t, rate in report.task_completion_rate().items()},
            }  # fmt: skip
            rows.append(row)
            print(f"{method} seed {seed} {mode}: {row['subtasks']:.1f} of {len(args.tasks)} "
                  f"({row['trained_tasks']:.1f} trained, {row['new_tasks']:.1f} new) [{time.perf_counter() - start:.0f} s]")  # fmt: skip

    args.out.mkdir(parents=True, exist_ok=True)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()} for row in rows)
    atomic_write_text(buffer.getvalue(), args.out / "zero_shot_eval.csv")

    def mean_std(values: list[float]) -> str:
        return f"{np.mean(values):.2f} ± {np.std(values):.2f}" if len(values) > 1 else f"{values[0]:.2f}"

    lines = [
        "# Zero-shot evaluation of the trained policies",
        "",
        f"Command: `python bench/zero_shot_eval.py {args.bench} --methods {' '.join(args.methods)} "
        f"--max-episode-steps {args.max_episode_steps} --episodes {args.episodes} --out {args.out}`",
        "",
        f"Policies trained on {', '.join(trained_on)} (`{args.bench}/bench.yml`), evaluated on "
        f"{len(args.tasks)} tasks: {', '.join(args.tasks)}; new: {', '.join(new_tasks) or 'none'}. "
        f"{args.episodes} episodes of {args.max_episode_steps} env steps per run and mode; "
        f"mean ± std over seeds of each run's mean.",
        "",
        f"| method | mode | seeds | subtasks of {len(args.tasks)} | of the {len(trained_on)} trained | "
        f"of the {len(new_tasks)} new | success (all {len(args.tasks)}) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for method in args.methods:
        for mode in MODES:
            mine = [r for r in rows if r["method"] == method and r["mode"] == mode]
            if mine:
                lines.append(f"| {method} | {mode} | {len(mine)} | {mean_std([r['subtasks'] for r in mine])} | "
                             f"{mean_std([r['trained_tasks'] for r in mine])} | {mean_std([r['new_tasks'] for r in mine])} | "
                             f"{np.mean([r['success_rate'] for r in mine]):.0%} |")  # fmt: skip
    lines += ["", "How often each task was done (deterministic policy, all seeds' episodes):", "",
              "| method | " + " | ".join(args.tasks) + " |", "|---|" + "---:|" * len(args.tasks)]  # fmt: skip
    for method in args.methods:
        mine = [r for r in rows if r["method"] == method and r["mode"] == "deterministic"]
        if mine:
            lines.append(
                f"| {method} | " + " | ".join(f"{np.mean([r['rate:' + t] for r in mine]):.0%}" for t in args.tasks) + " |"
            )
    lines += ["", f"Wall time: {time.perf_counter() - start:.0f} s.", ""]
    atomic_write_text("\n".join(lines), args.out / "zero_shot_eval.md")
    print(f"wrote {args.out / 'zero_shot_eval.md'}")


if __name__ == "__main__":
    main()
