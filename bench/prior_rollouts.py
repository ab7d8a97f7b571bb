"""What a skill prior does before any RL: kitchen episodes whose every skill comes from p(z|s).

For each skill model given (``NAME=PATH``), runs ``--episodes`` episodes of FrankaKitchen-v1
(``--max-episode-steps``, default the env's 280) in which each skill is drawn from the frozen
prior at the skill's first state, in one or more ``--modes``:

* ``sample``: z ~ p(z|s) (what the warm-up of HeliosSAC does);
* ``mean``: z = the prior mean;
* ``narrow``: z ~ N(mu, (0.5 sigma)^2), a policy half as wide as the prior: its KL to the
  prior is ``nz * (log 2 - 3/8)``, 3.2 nats at nz = 10, within the target divergence of 5.

The env counts all 7 tasks (``ZERO_SHOT_TASKS``), so the table shows, per prior and mode, how
often each task gets done (the 4 benchmark tasks and the 3 the default play data never does),
and the mean number of the 4 benchmark tasks done. Episode i is seeded ``--seed + i``; the
skill draws use their own generator seeded the same way, so a row repeats exactly.

    python bench/prior_rollouts.py helios=bench/results/learning/priors/helios/skill_model.pt \
        spirl=bench/results/learning/priors/spirl/skill_model.pt --episodes 20 \
        --out bench/results/prior_rollouts
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

warnings.filterwarnings("ignore")

from sb3_helios import SkillModel  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.envs.kitchen import DEFAULT_TASKS, ZERO_SHOT_TASKS, make_kitchen_env  # noqa: E402
from sb3_helios.envs.skill_wrapper import SkillActionWrapper, latent_to_action  # noqa: E402

MODES = {"sample": 1.0, "mean": 0.0, "narrow": 0.5}
LATENT_BOUND = 2.0


def run_episode(wrapper: SkillActionWrapper, skills: SkillModel, std_scale: float, seed: int) -> set[str]:
    """One episode of prior skills; returns the tasks completed."""
    gen = np.random.default_rng(seed)
    obs, _ = wrapper.reset(seed=seed)
    done_tasks: set[str] = set()
    while True:
        with torch.no_grad():
            mu, log_std = skills.prior_params(torch.as_tensor(obs, dtype=torch.float32)[None])
        mu, std = mu[0].numpy().astype(np.float64), np.exp(log_std[0].numpy().astype(np.float64))
        z = mu + std_scale * std * gen.standard_normal(mu.shape)
        obs, _, terminated, truncated, info = wrapper.step(latent_to_action(z, LATENT_BOUND))
        done_tasks.update(info.get("tasks_completed", []))
        if terminated or truncated:
            return done_tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("priors", nargs="+", metavar="NAME=PATH")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    parser.add_argument("--max-episode-steps", type=int, default=280)
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=Path("bench/results/prior_rollouts"))
    args = parser.parse_args()
    torch.set_num_threads(1)

    rows, start = [], time.time()
    for item in args.priors:
        name, _, path = item.partition("=")
        skills = SkillModel.load(path).eval()
        env = make_kitchen_env(tasks=ZERO_SHOT_TASKS, max_episode_steps=args.max_episode_steps)
        wrapper = SkillActionWrapper(env, skills, latent_bound=LATENT_BOUND)
        for mode in args.modes:
            counts = {task: 0 for task in ZERO_SHOT_TASKS}
            bench_done = []
            for i in range(args.episodes):
                done = run_episode(wrapper, skills, MODES[mode], args.seed + i)
                for task in done:
                    counts[task] += 1
                bench_done.append(len(done & set(DEFAULT_TASKS)))
            rows.append({"prior": name, "path": path, "mode": mode, "episodes": args.episodes,
                         "mean_benchmark_subtasks": float(np.mean(bench_done)),
                         "std_benchmark_subtasks": float(np.std(bench_done)),
                         "task_rate": {t: c / args.episodes for t, c in counts.items()}})
            print(f"{name:>10} {mode:>7}: {np.mean(bench_done):.2f} of 4; "
                  + ", ".join(f"{t} {c / args.episodes:.0%}" for t, c in counts.items() if c), flush=True)
        env.close()

    header = "| prior | mode | benchmark subtasks (of 4) | " + " | ".join(ZERO_SHOT_TASKS) + " |"
    lines = ["# Prior rollouts: every skill drawn from the frozen prior p(z|s), no RL", "",
             f"{args.episodes} episodes per row, {args.max_episode_steps}-step episodes, episode i seeded "
             f"{args.seed} + i; the cells give the fraction of episodes in which each task got done. "
             f"Modes: sample z ~ p(z|s); mean z = mu(s); narrow z ~ N(mu, (sigma/2)^2). Wall {time.time() - start:.0f} s.",
             "", header, "|---|---|---:|" + "---:|" * len(ZERO_SHOT_TASKS)]
    for r in rows:
        lines.append(f"| {r['prior']} | {r['mode']} | {r['mean_benchmark_subtasks']:.2f} ± {r['std_benchmark_subtasks']:.2f} | "
                     + " | ".join(f"{r['task_rate'][t]:.0%}" for t in ZERO_SHOT_TASKS) + " |")
    command = "python bench/prior_rollouts.py " + " ".join(args.priors) + (
        f" --episodes {args.episodes} --modes {' '.join(args.modes)} --max-episode-steps {args.max_episode_steps}"
        f" --out {args.out}")
    lines += ["", "Priors: " + ", ".join(f"{r['prior']} = `{r['path']}`" for r in rows[:: len(args.modes)]), "",
              f"Command: `{command}`", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text("\n".join(lines), args.out / "prior_rollouts.md")
    atomic_write_text(json.dumps(rows, indent=1), args.out / "prior_rollouts.json")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
