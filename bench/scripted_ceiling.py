"""How many of the 4 target subtasks can the scripted experts finish inside the RL episode?

The RL task (FrankaKitchen-v1, 280 steps) is judged at the step budget of the env, while the play
data was recorded in 450-step episodes. A skill prior imitates the data's speed, so the scripted
experts' own score in 280 steps is a ceiling for what skills cloned from them can reach.

    python bench/scripted_ceiling.py --out bench/results/scripted_ceiling.md
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from sb3_helios.data.kitchen_controller import CartesianController
from sb3_helios.data.kitchen_skills import make_skill
from sb3_helios.envs.kitchen import DEFAULT_TASKS, make_kitchen_env


def run_chain(order: tuple[str, ...], speed: float, seed: int, max_episode_steps: int) -> tuple[int, int]:
    """Run the scripted skills in ``order``; return (subtasks completed, env steps used)."""
    env = make_kitchen_env(tasks=DEFAULT_TASKS, max_episode_steps=max_episode_steps)
    env.reset(seed=seed)
    controller = CartesianController(env)
    rng = np.random.default_rng(seed)
    done, steps, completed = False, 0, 0
    for task in order:
        for action in make_skill(task, controller, rng=rng, speed=speed).run():
            _, reward, term, trunc, _ = env.step(np.clip(action, -1, 1))
            completed += int(round(reward))
            steps += 1
            if term or trunc:
                done = True
                break
        if done:
            break
    env.close()
    return completed, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--speeds", type=float, nargs="+", default=[0.85, 1.0, 1.2])
    parser.add_argument("--max-episode-steps", type=int, nargs="+", default=[280, 450])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    start = time.time()
    orders = list(itertools.permutations(DEFAULT_TASKS))
    for horizon in args.max_episode_steps:
        for speed in args.speeds:
            scores, best, used = [], 0.0, []
            for order in orders:
                per_seed = [run_chain(order, speed, s, horizon) for s in range(args.seeds)]
                mean = float(np.mean([c for c, _ in per_seed]))
                scores.append(mean)
                used.extend(n for c, n in per_seed if c == 4)
                best = max(best, mean)
            rows.append(
                dict(horizon=horizon, speed=speed, mean_over_orders=float(np.mean(scores)), best_order=best,
                     steps_for_4=float(np.mean(used)) if used else None)
            )
            print(rows[-1], flush=True)
    lines = [
        "# Scripted-expert ceiling inside the RL episode",
        "",
        f"All {len(orders)} orders of {', '.join(DEFAULT_TASKS)} x {args.seeds} seeds per row, no action noise, "
        f"no exploration; wall {time.time() - start:.0f} s.",
        "",
        "| episode steps | script speed | mean subtasks (all orders) | best order | mean steps when all 4 done |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s4 = "-" if r["steps_for_4"] is None else f"{r['steps_for_4']:.0f}"
        lines.append(f"| {r['horizon']} | {r['speed']:.2f} | {r['mean_over_orders']:.2f} | {r['best_order']:.2f} | {s4} |")
    lines += ["", "Command: `python bench/scripted_ceiling.py " + " ".join(
        f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
        for k, v in vars(args).items() if k != "out") + "`"]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
