"""Steps the scripted PointMaze controller takes on the target task (start (7, 1) -> goal (7, 10)), over reset seeds.

The measurement behind ``TARGET_EPISODE_STEPS`` (``sb3_helios/envs/pointmaze.py``):
    python bench/pointmaze_target_steps.py --seeds 20 --out bench/results/pointmaze_target_steps.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sb3_helios.data.pointmaze_play import MazePlayConfig, reach_goal
from sb3_helios.envs.pointmaze import TARGET_EPISODE_STEPS, TARGET_GOAL, TARGET_START, make_pointmaze_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    env = make_pointmaze_env(max_episode_steps=TARGET_EPISODE_STEPS)
    lines = [f"# Scripted controller on the PointMaze target {TARGET_START} -> {TARGET_GOAL}", "",
             f"    python bench/pointmaze_target_steps.py --seeds {args.seeds}", "", "| action noise | seeds | reached | steps (min / mean / max) |",
             "|---|---:|---:|---|"]  # fmt: skip
    for noise in (True, False):
        steps = [reach_goal(env, seed, MazePlayConfig(), noise=noise) for seed in range(args.seeds)]
        done = [s for s in steps if s is not None]
        std = MazePlayConfig().action_noise if noise else 0.0
        summary = f"{min(done)} / {np.mean(done):.0f} / {max(done)}" if done else "–"
        lines.append(f"| {std} | {args.seeds} | {len(done)} | {summary} |")
    env.close()
    lines += ["", f"Episode limit: {TARGET_EPISODE_STEPS} steps."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
