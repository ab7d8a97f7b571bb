"""Benchmark of scripted play collection: controller overhead next to physics, full-run summary.

1. Raw FrankaKitchen-v1 step rate (random actions) and scripted collection step rate, measured
   in alternating chunks in the same process so that load from other users hits both alike;
   prints both and their ratio (target >= 0.9).
2. Optionally a full default-size collection (``--run-full``) or the summary of one already
   made (``--summary DIR_OR_JSON``), reduced to per-task success rates, steps and wall time.

Results go to ``bench/results/collect_bench.{json,md}`` and ``<--name>.{json,md}`` (default
``collect_full``; the v1 dataset's summary is ``collect_full``, the v2 one's ``collect_full_v2``).

    python bench/collect_bench.py --steps 3000
    python bench/collect_bench.py --summary helios/kitchen-scripted-v2 --name collect_full_v2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore")

from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.data.kitchen_collect import (  # noqa: E402
    DEFAULT_DATASET_ID,
    PlayConfig,
    check_config,
    collect_dataset,
    make_play_env,
    play_episode,
)
from sb3_helios.data.minari_io import SUMMARY_FILENAME, resolve_output  # noqa: E402
from sb3_helios.data.play_pool import episode_seed  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def step_rates(total_steps: int, seed: int = 0) -> dict:
    """Raw env steps/s vs scripted-collection steps/s, interleaved chunk by chunk."""
    config = check_config(PlayConfig())
    env = make_play_env(config.tasks, config.episode_steps)
    raw_env = make_play_env(config.tasks, config.episode_steps)
    rng = np.random.default_rng(seed)
    raw_steps = raw_time = col_steps = col_time = 0
    index = 0
    raw_env.reset(seed=seed)
    # Time spent inside env.step during collection: the physics share, robust to load changes.
    inner = [0.0]
    env_step = env.step

    def timed_step(action):
        t = time.perf_counter()
        out = env_step(action)
        inner[0] += time.perf_counter() - t
        return out

    env.step = timed_step
    while col_steps < total_steps:
        # One collected episode, then as many raw steps, so both see the same machine load.
        t0 = time.perf_counter()
        ep = play_episode(env, index, episode_seed(seed, index), config)
        col_time += time.perf_counter() - t0
        col_steps += ep.steps
        index += 1
        t0 = time.perf_counter()
        for _ in range(ep.steps):
            _, _, term, trunc, _ = raw_env.step(rng.uniform(-1, 1, size=9))
            if term or trunc:
                raw_env.reset()
        raw_time += time.perf_counter() - t0
        raw_steps += ep.steps
    raw = raw_steps / raw_time
    col = col_steps / col_time
    return {
        "raw_env_steps_per_s": raw,
        "collect_steps_per_s": col,
        "ratio": col / raw,
        "env_step_share_of_collection": inner[0] / col_time,
        "env_steps_per_s_inside_collection": col_steps / inner[0],
        "steps_each": col_steps,
        "episodes": index,
        "target_ratio": 0.9,
    }


def _md_rates(r: dict) -> str:
    return (
        "# Scripted collection vs raw FrankaKitchen-v1 steps (one process)\n\n"
        f"Host: {platform.node()} ({os.cpu_count()} CPUs, shared with other users; load "
        f"{os.getloadavg()[0]:.1f} at the end). Chunks alternate so both rates see the same load.\n\n"
        "| measure | steps/s |\n|---|---:|\n"
        f"| raw env.step (random actions) | {r['raw_env_steps_per_s']:.0f} |\n"
        f"| scripted collection (controller + skills + recording) | {r['collect_steps_per_s']:.0f} |\n"
        f"| ratio (target >= 0.9) | {r['ratio']:.3f} |\n"
        f"| env.step alone, inside the collection | {r['env_steps_per_s_inside_collection']:.0f} |\n\n"
        f"Share of collection time spent in env.step (physics + env bookkeeping): "
        f"{100 * r['env_step_share_of_collection']:.1f}% -- the controller, skills and recording "
        f"take the rest. This share does not depend on the load from other users; the ratio does.\n\n"
        f"{r['steps_each']} steps each ({r['episodes']} episodes).\n"
    )


def full_summary(summary: dict) -> dict:
    """The parts of a collection summary worth committing."""
    keep = (
        "dataset_id",
        "profile",
        "episodes",
        "steps",
        "mean_episode_steps",
        "failures",
        "wall_time_s",
        "steps_per_s",
        "workers",
        "seed",
        "config",
        "episodes_by_tasks_completed",
    )
    out = {k: summary[k] for k in keep if k in summary}
    out["per_task"] = summary["per_task"]
    return out


def _md_full(s: dict) -> str:
    lines = [
        f"# Full scripted collection: {s['dataset_id']}\n",
        f"{s['episodes']} episodes, {s['steps']} steps (mean {s['mean_episode_steps']:.0f} per episode), "
        f"wall {s['wall_time_s'] / 60:.1f} min with {s['workers']} worker(s) "
        f"({s['steps_per_s']:.0f} steps/s); the 2 cores were shared with other users, so the time is pessimistic.\n",
        "| task | attempts | successes | success rate | mean steps |",
        "|---|---:|---:|---:|---:|",
    ]
    for task, row in s["per_task"].items():
        rate = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f}%"
        steps = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.0f}"
        lines.append(f"| {task} | {row['attempts']} | {row['successes']} | {rate} | {steps} |")
    lines.append(
        f"\nEpisodes by number of tasks completed (0..n): {s['episodes_by_tasks_completed']}; failed attempts: {s['failures']}.\n"
    )
    cfg = s.get("config", {})
    if cfg:
        lines.append(
            f"Profile: pace {cfg.get('pace', 'v1')}, {cfg.get('episode_steps')}-step episodes, action noise <= "
            f"{cfg.get('action_noise')}, explore prob {cfg.get('explore_prob')}, speed range {cfg.get('speed_range')}.\n"
        )
    if s.get("command"):
        lines.append(f"Command: `{s['command']}`\n")
    return "\n".join(lines)


def _save(name: str, data: dict, md: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(json.dumps(data, indent=2), RESULTS / f"{name}.json")
    atomic_write_text(md, RESULTS / f"{name}.md")
    print(md)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps per rate measurement")
    parser.add_argument("--skip-rates", action="store_true")
    parser.add_argument("--summary", help="dataset directory (or its collect_summary.json) to report")
    parser.add_argument("--run-full", action="store_true", help="run a full default collection too")
    parser.add_argument("--out", default=DEFAULT_DATASET_ID)
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--name", default="collect_full", help="results file stem for the full-run summary")
    parser.add_argument("--command", default=None, help="the collection command, recorded in the summary")
    args = parser.parse_args()

    if not args.skip_rates:
        rates = step_rates(args.steps)
        _save("collect_bench", rates, _md_rates(rates))
    summary = None
    if args.run_full:
        summary = collect_dataset(args.out, episodes=args.episodes, workers=args.workers, force=True)
    elif args.summary:
        path = Path(args.summary).expanduser()
        if path.is_dir():
            path = path / SUMMARY_FILENAME
        if not path.exists():
            path = resolve_output(args.summary)[1] / SUMMARY_FILENAME
        summary = json.loads(path.read_text())
    if summary is not None:
        s = full_summary(summary)
        if args.command:
            s["command"] = args.command
        _save(args.name, s, _md_full(s))


if __name__ == "__main__":
    main()
