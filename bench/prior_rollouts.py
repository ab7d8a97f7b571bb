"""What a skill prior does before any RL: kitchen episodes whose every skill comes from p(z|s).

For each skill model given (``NAME=PATH``), runs ``--episodes`` episodes of FrankaKitchen-v1
(``--max-episode-steps``, default the env's 280) in which each skill is drawn from the frozen
prior at the skill's first state, in one or more ``--modes``:

* ``sample``: z ~ p(z|s) (what the warm-up of HeliosSAC does);
* ``mean``: z = the prior mean;
* ``narrow``: z ~ N(mu, (0.5 sigma)^2), a policy half as wide as the prior: its KL to the
  prior is ``nz * (log 2 - 3/8)``, 3.2 nats at nz = 10, within the target divergence of 5;
* ``wide``: z ~ N(mu, (2 sigma)^2), the prior's tails (latents at the edge of the data);
* ``box``: the box action uniform on [-2, 2]^nz (what plain SAC's warm-up would try), which
  puts most skills outside the data's support;
* ``components``: z from the DPM's mixture with every component equally likely (rare skills
  as often as common ones), ignoring the state; only for priors with a DPM.

Besides completions, each row gives per task the fraction of episodes in which the task's
object moved at least 10 % of the way to its goal ("touched") and the mean over episodes of the
furthest it got (progress ``1 - |q - goal| / |q_0 - goal|``, read at every env step).

The env counts all 7 tasks (``ZERO_SHOT_TASKS``), so the table shows, per prior and mode, how
often each task gets done (the 4 benchmark tasks and the 3 the default play data never does),
and the mean number of the 4 benchmark tasks done. Episode i is seeded ``--seed + i``; the
skill draws use their own generator seeded the same way, so a row repeats exactly.

    python bench/prior_rollouts.py helios=bench/results/prior_helios_e100/skill_model.pt \
        spirl=bench/results/prior_spirl_e100/skill_model.pt --episodes 20 \
        --out bench/results/prior_rollouts
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

warnings.filterwarnings("ignore")

from sb3_helios import SkillModel  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.envs.kitchen import DEFAULT_TASKS, ZERO_SHOT_TASKS, make_kitchen_env  # noqa: E402
from sb3_helios.envs.skill_wrapper import SkillActionWrapper, latent_to_action  # noqa: E402

MODES = {"sample": 1.0, "mean": 0.0, "narrow": 0.5, "wide": 2.0, "box": None, "components": None}
TOUCH = 0.1  # progress that counts as having touched a task's object


class TaskProgress(gym.Wrapper):
    """Records, per kitchen task, the furthest its object got towards the goal in this episode."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.best: dict[str, float] = {}
        self._start: dict[str, np.ndarray] = {}

    def _progress(self) -> dict[str, float]:
        qpos = self.env.unwrapped.data.qpos
        out = {}
        for task in ZERO_SHOT_TASKS:
            q, goal = qpos[OBS_ELEMENT_INDICES[task]], OBS_ELEMENT_GOALS[task]
            start = np.linalg.norm(self._start[task] - goal)
            out[task] = float(max(0.0, 1.0 - np.linalg.norm(q - goal) / max(start, 1e-6)))
        return out

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        qpos = self.env.unwrapped.data.qpos
        self._start = {t: qpos[OBS_ELEMENT_INDICES[t]].copy() for t in ZERO_SHOT_TASKS}
        self.best = {t: 0.0 for t in ZERO_SHOT_TASKS}
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        for task, value in self._progress().items():
            self.best[task] = max(self.best[task], value)
        return out


LATENT_BOUND = 2.0


def draw_action(skills: SkillModel, obs: np.ndarray, mode: str, gen: np.random.Generator) -> np.ndarray:
    """The box action of one skill in ``mode`` (see the module docstring)."""
    nz = skills.latent_dim
    if mode == "box":
        return gen.uniform(-LATENT_BOUND, LATENT_BOUND, nz).astype(np.float32)
    if mode == "components":
        dpm = skills.dpm
        k = int(gen.integers(dpm.n_components_))
        cov = np.asarray(dpm.covariances_[k], dtype=np.float64)
        std = np.sqrt(np.diag(cov) if cov.ndim == 2 else cov)
        z = np.asarray(dpm.means_[k], dtype=np.float64) + std * gen.standard_normal(nz)
        return latent_to_action(z, LATENT_BOUND)
    with torch.no_grad():
        mu, log_std = skills.prior_params(torch.as_tensor(obs, dtype=torch.float32)[None])
    mu, std = mu[0].numpy().astype(np.float64), np.exp(log_std[0].numpy().astype(np.float64))
    z = mu + MODES[mode] * std * gen.standard_normal(mu.shape)
    return latent_to_action(z, LATENT_BOUND)


def run_episode(wrapper: SkillActionWrapper, skills: SkillModel, mode: str, seed: int) -> set[str]:
    """One episode of prior skills; returns the tasks completed."""
    gen = np.random.default_rng(seed)
    obs, _ = wrapper.reset(seed=seed)
    done_tasks: set[str] = set()
    while True:
        obs, _, terminated, truncated, info = wrapper.step(draw_action(skills, obs, mode, gen))
        done_tasks.update(info.get("tasks_completed", []))
        if terminated or truncated:
            return done_tasks


def report_lines(rows: list[dict[str, Any]], args: argparse.Namespace, wall: float | None) -> list[str]:
    """The markdown report: completions per task, then touches and progress on the tasks the data never does."""
    episodes, steps = rows[0]["episodes"], args.max_episode_steps
    header = "| prior | mode | benchmark subtasks (of 4) | " + " | ".join(ZERO_SHOT_TASKS) + " |"
    lines = [
        "# Prior rollouts: every skill drawn from the frozen prior p(z|s), no RL",
        "",
        f"{episodes} episodes per row, {steps}-step episodes, episode i seeded "
        f"{args.seed} + i; the cells give the fraction of episodes in which each task got done. "
        "Modes: sample z ~ p(z|s); mean z = mu(s); narrow z ~ N(mu, (sigma/2)^2); wide z ~ N(mu, (2 sigma)^2); "
        "box: actions uniform on the latent box; components: z from a uniformly chosen DPM component."
        + ("" if wall is None else f" Wall {wall:.0f} s."),
        "",
        header,
        "|---|---|---:|" + "---:|" * len(ZERO_SHOT_TASKS),
    ]
    for r in rows:
        lines.append(
            f"| {r['prior']} | {r['mode']} | {r['mean_benchmark_subtasks']:.2f} ± {r['std_benchmark_subtasks']:.2f} | "
            + " | ".join(f"{r['task_rate'][t]:.0%}" for t in ZERO_SHOT_TASKS)
            + " |"
        )
    if all("touch_rate" in r for r in rows):
        lines += [
            "",
            f"Touched (the task's object moved at least {TOUCH:.0%} of the way to its goal at some env step) "
            "and the mean over episodes of the furthest progress 1 - |q - goal| / |q_0 - goal|:",
            "",
            "| prior | mode | " + " | ".join(ZERO_SHOT_TASKS) + " |",
            "|---|---|" + "---:|" * len(ZERO_SHOT_TASKS),
        ]
        for r in rows:
            lines.append(
                f"| {r['prior']} | {r['mode']} | "
                + " | ".join(f"{r['touch_rate'][t]:.0%} ({r['mean_progress'][t]:.2f})" for t in ZERO_SHOT_TASKS)
                + " |"
            )
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    priors = {r["prior"]: r["path"] for r in rows}
    command = (
        "python bench/prior_rollouts.py "
        + " ".join(f"{n}={p}" for n, p in priors.items())
        + (f" --episodes {episodes} --modes {' '.join(modes)} --max-episode-steps {steps} --out {args.out}")
    )
    lines += ["", "Priors: " + ", ".join(f"{n} = `{p}`" for n, p in priors.items()), "", f"Command: `{command}`", ""]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("priors", nargs="+", metavar="NAME=PATH")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    parser.add_argument("--max-episode-steps", type=int, default=280)
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=Path("bench/results/prior_rollouts"))
    parser.add_argument("--render-only", action="store_true", help="rewrite the markdown from OUT/prior_rollouts.json")
    args = parser.parse_args()
    torch.set_num_threads(1)

    rows, start = [], time.time()
    if args.render_only:
        rows = json.loads((args.out / "prior_rollouts.json").read_text())
        args.priors = []
    for item in args.priors:
        name, _, path = item.partition("=")
        skills = SkillModel.load(path).eval()
        progress = TaskProgress(make_kitchen_env(tasks=ZERO_SHOT_TASKS, max_episode_steps=args.max_episode_steps))
        wrapper = SkillActionWrapper(progress, skills, latent_bound=LATENT_BOUND)
        for mode in args.modes:
            if mode == "components" and skills.dpm is None:
                continue
            counts = {task: 0 for task in ZERO_SHOT_TASKS}
            touched = {task: 0 for task in ZERO_SHOT_TASKS}
            furthest = {task: [] for task in ZERO_SHOT_TASKS}
            bench_done = []
            for i in range(args.episodes):
                done = run_episode(wrapper, skills, mode, args.seed + i)
                for task in done:
                    counts[task] += 1
                for task, value in progress.best.items():
                    touched[task] += value >= TOUCH
                    furthest[task].append(value)
                bench_done.append(len(done & set(DEFAULT_TASKS)))
            rows.append(
                {
                    "prior": name,
                    "path": path,
                    "mode": mode,
                    "episodes": args.episodes,
                    "mean_benchmark_subtasks": float(np.mean(bench_done)),
                    "std_benchmark_subtasks": float(np.std(bench_done)),
                    "task_rate": {t: c / args.episodes for t, c in counts.items()},
                    "touch_rate": {t: c / args.episodes for t, c in touched.items()},
                    "mean_progress": {t: float(np.mean(v)) for t, v in furthest.items()},
                }
            )
            print(
                f"{name:>10} {mode:>10}: {np.mean(bench_done):.2f} of 4; "
                + ", ".join(f"{t} {c / args.episodes:.0%}" for t, c in counts.items() if c)
                + "; touched "
                + ", ".join(f"{t} {c / args.episodes:.0%}" for t, c in touched.items() if c),
                flush=True,
            )
        wrapper.close()

    lines = report_lines(rows, args, None if args.render_only else time.time() - start)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text("\n".join(lines), args.out / "prior_rollouts.md")
    if not args.render_only:
        atomic_write_text(json.dumps(rows, indent=1), args.out / "prior_rollouts.json")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
