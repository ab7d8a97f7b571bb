"""How many of the 4 target subtasks can the scripted experts finish inside the RL episode?

The RL task (FrankaKitchen-v1) is judged at the env's own 280-step budget. A skill prior imitates
the data's speed, so the scripted experts' own score in 280 steps is a ceiling for what skills
cloned from them can reach.

1. Nominal: every order of the 4 benchmark tasks, the nominal script (no randomisation, no action
   noise, no exploration), per script pace and speed.
2. ``--noisy N``: N play episodes of a collection profile (its randomised skills, speeds, action
   noise and explore motion), each a full chain of the 4 tasks in a random order: the share that
   gets all 4 done within the episode.

    python bench/scripted_ceiling.py --seeds 1 --speeds 1.0 --max-episode-steps 280 --noisy 200 \
        --out bench/results/scripted_ceiling.md
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore")

from sb3_helios.data.kitchen_collect import DEFAULT_PROFILE, PLAY_PROFILES, make_play_env, play_config, play_episode  # noqa: E402
from sb3_helios.data.kitchen_controller import CartesianController  # noqa: E402
from sb3_helios.data.kitchen_skills import DEFAULT_PACE, PACES, make_skill  # noqa: E402
from sb3_helios.data.play_pool import episode_seed  # noqa: E402
from sb3_helios.envs.kitchen import DEFAULT_TASKS, make_kitchen_env  # noqa: E402


def run_chain(
    order: tuple[str, ...], speed: float, seed: int, max_episode_steps: int, pace: str = DEFAULT_PACE
) -> tuple[int, int]:
    """Run the scripted skills in ``order``; return (subtasks completed, env steps used)."""
    env = make_kitchen_env(tasks=DEFAULT_TASKS, max_episode_steps=max_episode_steps)
    env.reset(seed=seed)
    controller = CartesianController(env)
    rng = np.random.default_rng(seed)
    done, steps, completed = False, 0, 0
    for task in order:
        for action in make_skill(task, controller, rng=rng, speed=speed, randomize=False, pace=pace).run():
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


def noisy_chains(profile: str, episodes: int, horizon: int, seed: int = 1000) -> dict:
    """``episodes`` play episodes of ``profile`` with full 4-task chains in random orders."""
    config = play_config(profile, tasks=DEFAULT_TASKS, episode_steps=horizon)
    env = make_play_env(config.tasks, horizon)
    full, n_done, finish = 0, [], []
    attempts = dict.fromkeys(DEFAULT_TASKS, 0)
    successes = dict.fromkeys(DEFAULT_TASKS, 0)
    for i in range(episodes):
        order = np.random.default_rng([seed, i]).permutation(len(DEFAULT_TASKS))
        chain = [DEFAULT_TASKS[j] for j in order]
        ep = play_episode(env, i, episode_seed(seed, i), config, chain=chain)
        n_done.append(len(ep.completed))
        if len(ep.completed) == len(DEFAULT_TASKS):
            full += 1
            finish.append(int(np.argmax(ep.infos["tasks_completed"].all(axis=1))))
        for task, _, ok in ep.attempts:
            attempts[task] += 1
            successes[task] += int(ok)
    env.close()
    return dict(
        profile=profile, horizon=horizon, episodes=episodes, all_done_rate=full / episodes,
        mean_subtasks=float(np.mean(n_done)), mean_steps_for_4=float(np.mean(finish)) if finish else None,
        max_steps_for_4=max(finish) if finish else None,
        attempt_success={t: successes[t] / attempts[t] if attempts[t] else None for t in DEFAULT_TASKS},
        attempts=attempts,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--speeds", type=float, nargs="+", default=[1.0])
    parser.add_argument("--max-episode-steps", type=int, nargs="+", default=[280])
    parser.add_argument("--pace", nargs="+", default=[DEFAULT_PACE], choices=list(PACES), help="script paces (nominal rows)")
    parser.add_argument("--noisy", type=int, default=0, help="play episodes per horizon for the noisy-chain rate (0: none)")
    parser.add_argument("--profile", default=DEFAULT_PROFILE, choices=list(PLAY_PROFILES), help="play profile of --noisy")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows, noisy = [], []
    start = time.time()
    orders = list(itertools.permutations(DEFAULT_TASKS))
    for horizon in args.max_episode_steps:
        for pace in args.pace:
            for speed in args.speeds:
                scores, best, worst, used = [], 0.0, 4.0, []
                for order in orders:
                    per_seed = [run_chain(order, speed, s, horizon, pace) for s in range(args.seeds)]
                    mean = float(np.mean([c for c, _ in per_seed]))
                    scores.append(mean)
                    used.extend(n for c, n in per_seed if c == 4)
                    best, worst = max(best, mean), min(worst, mean)
                rows.append(
                    dict(horizon=horizon, pace=pace, speed=speed, mean_over_orders=float(np.mean(scores)), best_order=best,
                         worst_order=worst, orders_all_4=int(sum(s == 4 for s in scores)),
                         steps_for_4=float(np.mean(used)) if used else None, max_steps_for_4=max(used) if used else None)
                )  # fmt: skip
                print(rows[-1], flush=True)
        if args.noisy:
            noisy.append(noisy_chains(args.profile, args.noisy, horizon))
            print(noisy[-1], flush=True)
    lines = [
        "# Scripted-expert ceiling inside the RL episode",
        "",
        f"Nominal script: all {len(orders)} orders of {', '.join(DEFAULT_TASKS)} x {args.seeds} seed(s) per row, "
        "no randomisation, no action noise, no exploration. Steps are env steps until the 4th subtask is done.",
        "",
        "| episode steps | pace | script speed | mean subtasks (all orders) | best order | worst order | orders with all 4 | "
        "mean steps when all 4 done | max steps when all 4 done |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s4 = "-" if r["steps_for_4"] is None else f"{r['steps_for_4']:.0f}"
        m4 = "-" if r["max_steps_for_4"] is None else str(r["max_steps_for_4"])
        lines.append(
            f"| {r['horizon']} | {r['pace']} | {r['speed']:.2f} | {r['mean_over_orders']:.2f} | {r['best_order']:.2f} | "
            f"{r['worst_order']:.2f} | {r['orders_all_4']}/{len(orders)} | {s4} | {m4} |"
        )
    if noisy:
        lines += [
            "",
            f"Noisy play chains: play episodes of the `{args.profile}` collection profile (randomised skills and speeds, "
            "action noise, explore motion), each a full chain of the 4 tasks in a random order.",
            "",
            "| episode steps | episodes | all 4 done | mean subtasks | mean / max steps when all 4 done | "
            + " | ".join(f"{t} attempt success" for t in DEFAULT_TASKS)
            + " |",
            "|---:|---:|---:|---:|---:|" + "---:|" * len(DEFAULT_TASKS),
        ]
        for n in noisy:
            s4 = "-" if n["mean_steps_for_4"] is None else f"{n['mean_steps_for_4']:.0f} / {n['max_steps_for_4']}"
            rates = " | ".join(
                "-" if n["attempt_success"][t] is None else f"{100 * n['attempt_success'][t]:.1f}%" for t in DEFAULT_TASKS
            )
            lines.append(
                f"| {n['horizon']} | {n['episodes']} | {100 * n['all_done_rate']:.1f}% | {n['mean_subtasks']:.2f} | {s4} | {rates} |"
            )
    cmd = " ".join(
        f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
        for k, v in vars(args).items() if k != "out" and v is not None
    )  # fmt: skip
    lines += ["", f"Wall {time.time() - start:.0f} s. Command: `python bench/scripted_ceiling.py {cmd}`"]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps({"nominal": rows, "noisy": noisy}, indent=2))


if __name__ == "__main__":
    main()
