"""Quick statistical check of the scripted skills in play episodes (nothing is written to disk).

Runs ``--episodes`` play episodes with the same generator as ``helios-sb3 collect`` (random
chains, randomised skills, action noise, explore motion) and reports, per task, the success
rate, steps of successful and failed attempts, and which task ran just before each failure.
Results go to ``bench/results/skill_success.{json,md}``.

    python bench/skill_success.py --episodes 100 --seed 1
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore")

from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.data.kitchen_collect import PlayConfig, check_config, generate_episodes  # noqa: E402
from sb3_helios.envs.kitchen import DEFAULT_TASKS  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def run(episodes: int, seed: int, workers: int, tasks: tuple[str, ...]) -> dict:
    """Per-task success of ``episodes`` play episodes of a collection with ``seed``."""
    config = check_config(PlayConfig(tasks=tasks))
    attempts: Counter = Counter()
    successes: Counter = Counter()
    steps_ok: dict[str, list[int]] = {t: [] for t in config.tasks}
    steps_fail: dict[str, list[int]] = {t: [] for t in config.tasks}
    after: dict[str, Counter] = {t: Counter() for t in config.tasks}
    failures = []
    start = time.perf_counter()
    total_steps = 0
    for ep in generate_episodes(episodes, seed, config, workers):
        total_steps += ep.steps
        prev = "reset"
        for task, n, ok in ep.attempts:
            attempts[task] += 1
            successes[task] += int(ok)
            (steps_ok if ok else steps_fail)[task].append(n)
            if not ok:
                after[task][prev] += 1
                failures.append({"episode": ep.index, "seed": ep.seed, "task": task, "steps": n, "after": prev})
            prev = task
    wall = time.perf_counter() - start
    per_task = {
        t: {
            "attempts": attempts[t],
            "successes": successes[t],
            "success_rate": successes[t] / attempts[t] if attempts[t] else None,
            "mean_steps_ok": float(np.mean(steps_ok[t])) if steps_ok[t] else None,
            "max_steps_ok": int(max(steps_ok[t])) if steps_ok[t] else None,
            "failed_steps": steps_fail[t],
            "failures_after": dict(after[t]),
        }
        for t in config.tasks
    }
    return {
        "episodes": episodes,
        "seed": seed,
        "workers": workers,
        "tasks": list(config.tasks),
        "steps": total_steps,
        "wall_time_s": wall,
        "per_task": per_task,
        "failures": failures,
    }


def to_markdown(result: dict) -> str:
    lines = [
        f"# Scripted skill success in play episodes (seed {result['seed']})",
        "",
        f"{result['episodes']} episodes, {result['steps']} steps, wall {result['wall_time_s']:.0f} s "
        f"with {result['workers']} worker(s).",
        "",
        "| task | attempts | successes | success rate | mean steps (ok) | max steps (ok) | failures after |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for task, row in result["per_task"].items():
        rate = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f}%"
        mean = "-" if row["mean_steps_ok"] is None else f"{row['mean_steps_ok']:.0f}"
        after = ", ".join(f"{k}: {v}" for k, v in row["failures_after"].items()) or "-"
        lines.append(
            f"| {task} | {row['attempts']} | {row['successes']} | {rate} | {mean} | {row['max_steps_ok'] or '-'} | {after} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    parser.add_argument("--no-save", action="store_true", help="print only")
    args = parser.parse_args()
    result = run(args.episodes, args.seed, args.workers, tuple(args.tasks))
    md = to_markdown(result)
    print(md)
    for f in result["failures"]:
        print(f)
    if not args.no_save:
        RESULTS.mkdir(exist_ok=True)
        atomic_write_text(json.dumps(result, indent=2), RESULTS / "skill_success.json")
        atomic_write_text(md, RESULTS / "skill_success.md")


if __name__ == "__main__":
    main()
