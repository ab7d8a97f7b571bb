"""Scripted multi-task play data for FrankaKitchen-v1, written as a Minari dataset.

Each episode chains a random subset of the chosen tasks in random order (scripted skills
with randomised offsets, speeds, action noise and free "explore" motion in between), so the
data is unstructured play like ``D4RL/kitchen/mixed-v2`` and has the same spaces: dict
observations (``observation``, ``achieved_goal``, ``desired_goal``), actions Box(-1, 1, (9,)).

Output layout (:mod:`sb3_helios.data.minari_io`). ``out`` is a Minari id (``namespace/name-vN``,
e.g. ``helios/kitchen-scripted-v2``, under ``$MINARI_DATASETS_PATH``) or a directory holding
``data/`` (:func:`~sb3_helios.data.minari_io.load_collected` loads either). ``collect_summary.json``
and ``checksums.sha256`` (the sha256 of the files in ``data/``, verified by every load) lie beside
``data/``. Each episode stores its reset seed (Minari's episode ``seed``) so that
``env.reset(seed=seed)`` and the stored actions replay it exactly; per-episode metadata (``tasks_attempted``, ``tasks_completed``, JSON lists) is in the
episode attributes (``dataset.storage.get_episode_metadata``), and per-step infos hold the
running skill (``skill``: index into ``KITCHEN_TASKS``, -1 = explore) and the cumulative
completion mask over the env's tasks (``tasks_completed``).

Dataset versions. :data:`DATASET_PROFILES` maps each published dataset id to its play
profile in :data:`PLAY_PROFILES` (script pace, episode length, noise, exploration), so that an
id always regenerates the same data: ``helios/kitchen-scripted-v1`` is the original pace
(~85 steps a task, 450-step episodes), ``helios/kitchen-scripted-v2`` (the default) is paced to
the env's own 280-step episodes. Any other id or path gets :data:`DEFAULT_PROFILE` unless a
profile is named (``--profile``); ``helios-sb3 collect`` offers this collector's own parameters as
the flags of :data:`COLLECT_OPTIONS`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.d4rl_plans import MIXED_PLANS
from sb3_helios.data.minari_io import (
    PlayedEpisode,
    check_collect_counts,
    dataset_exists,
    resolve_output,
    write_play_dataset,
)
from sb3_helios.data.play_pool import episode_seed, generate_in_order
from sb3_helios.domains import domain_by_name
from sb3_helios.envs.kitchen import DEFAULT_MAX_EPISODE_STEPS, DEFAULT_TASKS, KITCHEN_TASKS, make_kitchen_env, validate_tasks

# The controller and the skills (MuJoCo) are imported where episodes are played: `helios-sb3 collect`
# reads this module's COLLECT_OPTIONS and collect_dataset's signature while it builds its parser.
if TYPE_CHECKING:
    from sb3_helios.data.kitchen_controller import CartesianController

DEFAULT_DATASET_ID = domain_by_name("kitchen").dataset_id
DEFAULT_EPISODES = 600


@dataclass(frozen=True)
class PlayConfig:
    """How play episodes are generated.

    :param tasks: tasks the chains are drawn from.
    :param episode_steps: step limit of an episode (the env's ``max_episode_steps``).
    :param action_noise: largest std of the Gaussian noise on the arm actions (drawn per episode).
    :param explore_prob: chance of a free explore motion before each task and at the end.
    :param speed_range: range of the per-skill speed factor.
    :param pace: the scripts' timing, a name in ``kitchen_skills.PACES``.
    :param explore_steps: range of the length of an explore motion (``[low, high)`` steps).
    :param fit_slack: steps beyond a task's typical length that must be left to start it.
    :param plans: when given, each episode plays one of these task orders in full (drawn
        uniformly), instead of a random subset and order of ``tasks``; ``tasks`` are then only
        the env's goals (what the stored rewards count), as in D4RL's ``kitchen-mixed``.

    The defaults are the ``v2`` profile (:data:`PLAY_PROFILES`).
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    episode_steps: int = DEFAULT_MAX_EPISODE_STEPS
    action_noise: float = 0.1
    speed_range: tuple[float, float] = (0.9, 1.2)
    pace: str = "v2"
    explore_steps: tuple[int, int] = (4, 12)
    explore_prob: float = 0.2
    fit_slack: int = 0
    plans: tuple[tuple[str, ...], ...] | None = None


#: The play profile of each dataset version: one place for "which scripts made which data".
PLAY_PROFILES: dict[str, PlayConfig] = {
    # The original scripts: ~85 steps a task, 450-step episodes like the official mixed data.
    "v1": PlayConfig(
        episode_steps=450, pace="v1", explore_prob=0.5, speed_range=(0.85, 1.2), explore_steps=(6, 20), fit_slack=10
    ),
    # Paced to the env's own 280-step episodes (4 tasks in ~240 steps without noise).
    "v2": PlayConfig(),
    # D4RL kitchen-mixed's plans (none of them the target chain) at the v2 pace, in 450-step
    # episodes like the official data; the goals (rewards) are the 4 target tasks, as there.
    "mixed": PlayConfig(episode_steps=450, plans=MIXED_PLANS),
}
#: Published dataset ids and the profile that (re)generates each one.
DATASET_PROFILES: dict[str, str] = {
    "helios/kitchen-scripted-v1": "v1",
    "helios/kitchen-scripted-v2": "v2",
    "helios/kitchen-mixed-v0": "mixed",
}
DEFAULT_PROFILE = DATASET_PROFILES[DEFAULT_DATASET_ID]
#: Episode length of the default profile (the env's own ``max_episode_steps``).
DEFAULT_EPISODE_STEPS = PLAY_PROFILES[DEFAULT_PROFILE].episode_steps


#: ``helios-sb3 collect``'s flags for this collector's own parameters (argparse keyword arguments by parameter name).
COLLECT_OPTIONS: Mapping[str, Mapping[str, Any]] = {
    "tasks": {
        "nargs": "+",
        "metavar": "TASK",
        "help": f"kitchen: tasks the play chains use (quote names with spaces); valid: {', '.join(KITCHEN_TASKS)}",
    },
    "profile": {
        "metavar": "{" + ",".join(PLAY_PROFILES) + "}",
        "help": "kitchen: play profile (script pace, episode length, noise); default: the --out id's version ("
        + ", ".join(f"{k} -> {v}" for k, v in DATASET_PROFILES.items())
        + "), else the latest",
    },
    "episode_steps": {
        "type": int,
        "help": "kitchen: step limit per episode (default: the profile's: "
        + ", ".join(f"{k} {v.episode_steps}" for k, v in PLAY_PROFILES.items())
        + ")",
    },
}


def profile_for(out: str | os.PathLike) -> str:
    """The play profile of the dataset ``out``: its version's for a published id, else the default."""
    return DATASET_PROFILES.get(str(out), DEFAULT_PROFILE)


def play_config(
    profile: str | None = None, tasks: Sequence[str] | None = None, episode_steps: int | None = None
) -> PlayConfig:
    """The :class:`PlayConfig` of ``profile`` (default :data:`DEFAULT_PROFILE`), tasks / length overridden."""
    name = DEFAULT_PROFILE if profile is None else str(profile)
    if name not in PLAY_PROFILES:
        raise HeliosError(f"unknown play profile {name!r}; valid profiles are: {', '.join(PLAY_PROFILES)}")
    config = PLAY_PROFILES[name]
    if tasks is not None:
        config = replace(config, tasks=tuple(tasks))
    if episode_steps is not None:
        config = replace(config, episode_steps=int(episode_steps))
    return config


@dataclass
class EpisodeResult(PlayedEpisode):
    """One generated episode: Minari buffers plus what the scripts did."""

    attempted: list[str] = field(default_factory=list)
    completed: list[str] = field(default_factory=list)
    #: (task, steps the skill ran, success) per attempt.
    attempts: list[tuple[str, int, bool]] = field(default_factory=list)
    #: the chain the episode set out to play (its tail is dropped where the episode ran out of steps).
    plan: list[str] = field(default_factory=list)


def make_play_env(tasks: Sequence[str] = DEFAULT_TASKS, episode_steps: int = DEFAULT_EPISODE_STEPS) -> gym.Env:
    """FrankaKitchen-v1 configured like the official mixed data (dict observations)."""
    return make_kitchen_env(
        tasks,
        max_episode_steps=episode_steps,
        flat_observation=False,
        remove_task_when_completed=False,
        terminate_on_tasks_completed=False,
    )


def check_config(config: PlayConfig) -> PlayConfig:
    """Validate ``config``: known tasks and pace, and every task fits an episode on its own."""
    from sb3_helios.data.kitchen_skills import PACES

    tasks = tuple(validate_tasks(config.tasks))
    if config.pace not in PACES:
        raise HeliosError(f"unknown script pace {config.pace!r}; valid paces are: {', '.join(PACES)}")
    typical = PACES[config.pace].typical_steps
    if int(config.episode_steps) <= 0:
        raise HeliosError(f"--episode-steps must be > 0, got {config.episode_steps}")
    plans = None if config.plans is None else tuple(tuple(validate_tasks(plan)) for plan in config.plans)
    if plans is not None and not plans:
        raise HeliosError("the play profile's plan list is empty; give at least one task order")
    # A chain is cut where the episode ends (like a random one), but each task must fit alone.
    too_long = [t for t in played_tasks(replace(config, plans=plans)) if typical[t] + 20 > config.episode_steps]
    if too_long:
        need = max(typical[t] for t in too_long) + 20
        raise HeliosError(
            f"episodes of {config.episode_steps} steps cannot fit the scripted chain for task(s) "
            f"{too_long}; use --episode-steps >= {need} or drop those tasks"
        )
    if config.action_noise < 0 or not 0 <= config.explore_prob <= 1:
        raise HeliosError("action_noise must be >= 0 and explore_prob in [0, 1]")
    lo, hi = (int(v) for v in config.explore_steps)
    if not 0 < lo < hi:
        raise HeliosError(f"explore_steps must be a range 0 < low < high, got {config.explore_steps}")
    return PlayConfig(
        tasks=tasks,
        episode_steps=int(config.episode_steps),
        action_noise=float(config.action_noise),
        explore_prob=float(config.explore_prob),
        speed_range=tuple(config.speed_range),
        pace=str(config.pace),
        explore_steps=(lo, hi),
        fit_slack=int(config.fit_slack),
        plans=plans,
    )


def _explore(
    controller: CartesianController, rng: np.random.Generator, max_steps: int, steps: tuple[int, int] = (6, 20)
) -> Iterator[np.ndarray]:
    """Free motion to a random pose in open space in front of the kitchen (``steps``: length range)."""
    from sb3_helios.data.kitchen_controller import HAND_FORWARD, rot_axis

    target = np.array([rng.uniform(-0.55, -0.05), rng.uniform(0.22, 0.42), rng.uniform(2.0, 2.4)])
    axis = rng.normal(size=3)
    rot = rot_axis(axis, rng.uniform(0.0, 0.35)) @ HAND_FORWARD
    finger = float(rng.uniform(0.0, 0.04))
    step = float(rng.uniform(0.03, 0.06))
    for _ in range(min(int(rng.integers(*steps)), max_steps)):
        yield controller.action(target, rot, finger, max_step=step)


def _copy_goal(goal: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.array(v, dtype=np.float64, copy=True) for k, v in goal.items()}


def episode_draws(
    seed: int, config: PlayConfig, chain: Sequence[str] | None = None
) -> tuple[np.random.Generator, float, list[str]]:
    """An episode's first random draws: (its generator after them, the action-noise scale, the chain to play).

    The chain is one of ``config.plans``, else a random subset and order of ``config.tasks``
    (``chain``, when given, is played as is). One function, so that a dataset's card can tell
    which plan each episode drew from its seed alone.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    noise = float(rng.uniform(0.0, config.action_noise))
    if chain is not None:
        return rng, noise, list(validate_tasks(chain))
    if config.plans is not None:
        return rng, noise, list(config.plans[int(rng.integers(len(config.plans)))])
    order = list(rng.permutation(len(config.tasks)))
    tasks = [config.tasks[i] for i in order]
    # Play covers every chain length, most often the full chain.
    n_tasks = len(tasks) if rng.random() < 0.6 else int(rng.integers(1, len(tasks) + 1))
    return rng, noise, tasks[:n_tasks]


def play_episode(env: gym.Env, index: int, seed: int, config: PlayConfig, chain: Sequence[str] | None = None) -> EpisodeResult:
    """Generate one play episode in ``env`` (made by :func:`make_play_env`).

    :param index: the episode's index (its Minari id).
    :param seed: reset seed; it also seeds the scripts' randomisation.
    :param chain: play exactly these tasks in this order (default: one of ``config.plans``, or
        a random subset and order of ``config.tasks``, as in the datasets).

    Completion is tracked for the env's tasks (from its infos) and for every task of the chain
    (by the env's own threshold on the true state), so plans beyond the goals are scored too.
    """
    from sb3_helios.data.kitchen_controller import CartesianController
    from sb3_helios.data.kitchen_skills import get_pace, make_skill, task_done

    rng, noise, chain = episode_draws(seed, config, chain)
    env_tasks = list(env.unwrapped.goal.keys())
    obs, _ = env.reset(seed=int(seed))
    controller = CartesianController(env)
    horizon = config.episode_steps
    pace = get_pace(config.pace)
    typical, budget = pace.typical_steps, pace.step_budget

    observations = [obs["observation"].copy()]
    achieved = [_copy_goal(obs["achieved_goal"])]
    desired = [_copy_goal(obs["desired_goal"])]
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    terms: list[bool] = []
    truncs: list[bool] = []
    skill_ids = [-1]
    masks = [np.zeros(len(env_tasks), dtype=bool)]
    completed: list[str] = []
    #: chain tasks the env has no goal for: their completion is read off the sim state.
    off_goal: list[str] = []

    def step(action: np.ndarray, skill_id: int) -> bool:
        """Step the env; return True when the episode must end."""
        action = np.asarray(action, dtype=np.float64).copy()
        if noise > 0:
            action[:7] += rng.normal(0.0, noise, size=7)
        action = np.clip(action, -1.0, 1.0)
        o, r, term, trunc, info = env.step(action)
        observations.append(o["observation"].copy())
        achieved.append(_copy_goal(o["achieved_goal"]))
        desired.append(_copy_goal(o["desired_goal"]))
        actions.append(action)
        rewards.append(float(r))
        terms.append(bool(term))
        truncs.append(bool(trunc))
        skill_ids.append(skill_id)
        done_tasks = info.get("episode_task_completions", [])
        for t in done_tasks:
            if t not in completed:
                completed.append(t)
        for t in off_goal:
            if t not in completed and task_done(env.unwrapped.data, t):
                completed.append(t)
        masks.append(np.array([t in done_tasks for t in env_tasks], dtype=bool))
        return bool(term or trunc)

    off_goal.extend(t for t in chain if t not in env_tasks)
    attempted: list[str] = []
    attempts: list[tuple[str, int, bool]] = []
    ended = False
    for task in chain:
        remaining = horizon - len(actions)
        if ended or remaining < typical[task] + config.fit_slack:
            continue  # this one cannot fit any more; a shorter one later might
        if rng.random() < config.explore_prob and remaining > typical[task] + 40:
            for a in _explore(controller, rng, remaining - typical[task] - 25, config.explore_steps):
                if step(a, -1):
                    ended = True
                    break
        if ended:
            break
        skill = make_skill(task, controller, rng=rng, speed=float(rng.uniform(*config.speed_range)), pace=pace)
        attempted.append(task)
        skill_id = KITCHEN_TASKS.index(task)
        n = 0
        for a in skill.run():
            n += 1
            if step(a, skill_id):
                ended = True
                break
            if n >= budget[task]:
                break
        attempts.append((task, n, task in completed))
    if not ended and rng.random() < config.explore_prob:
        for a in _explore(controller, rng, horizon - len(actions), config.explore_steps):
            if step(a, -1):
                break
    if not truncs[-1] and not terms[-1]:
        # We stop the episode here (the script is finished): mark it as truncated.
        truncs[-1] = True

    obs_dict = {
        "observation": np.asarray(observations),
        "achieved_goal": {t: np.asarray([g[t] for g in achieved]) for t in env_tasks},
        "desired_goal": {t: np.asarray([g[t] for g in desired]) for t in env_tasks},
    }
    return EpisodeResult(
        index=index,
        seed=int(seed),
        observations=obs_dict,
        actions=np.asarray(actions),
        rewards=np.asarray(rewards, dtype=np.float64),
        terminations=np.asarray(terms, dtype=bool),
        truncations=np.asarray(truncs, dtype=bool),
        infos={"skill": np.asarray(skill_ids, dtype=np.int64), "tasks_completed": np.asarray(masks)},
        attempted=attempted,
        completed=completed,
        attempts=attempts,
        plan=list(chain),
    )


# --- workers ---------------------------------------------------------------------------
def _play_env(config: PlayConfig) -> gym.Env:
    """A worker's env (module level: a spawned worker imports it)."""
    return make_play_env(config.tasks, config.episode_steps)


def generate_episodes(episodes: int, seed: int, config: PlayConfig, workers: int = 1) -> Iterator[EpisodeResult]:
    """Yield ``episodes`` play episodes in index order; the result does not depend on ``workers``."""
    jobs = [(i, episode_seed(seed, i)) for i in range(episodes)]
    return generate_in_order(_play_env, play_episode, jobs, config, workers)


class _Stats:
    """Running per-task counts for the summary."""

    def __init__(self, tasks: Sequence[str]) -> None:
        self.tasks = list(tasks)
        self.attempts = dict.fromkeys(self.tasks, 0)
        self.successes = dict.fromkeys(self.tasks, 0)
        self.skill_steps: dict[str, list[int]] = {t: [] for t in self.tasks}
        self.failures: list[dict[str, Any]] = []
        self.episodes = 0
        self.steps = 0
        self.completed_per_episode: list[int] = []
        self.records: list[dict[str, Any]] = []

    def add(self, ep: EpisodeResult) -> None:
        self.episodes += 1
        self.steps += ep.steps
        self.completed_per_episode.append(len(ep.completed))
        for task, n, ok in ep.attempts:
            self.attempts[task] += 1
            self.successes[task] += int(ok)
            if ok:
                self.skill_steps[task].append(n)
            else:
                self.failures.append({"episode": ep.index, "seed": ep.seed, "task": task, "steps": n})
        self.records.append(
            {
                "id": ep.index,
                "seed": ep.seed,
                "steps": ep.steps,
                "plan": ep.plan,
                "attempted": ep.attempted,
                "completed": ep.completed,
            }
        )

    def summary(self, wall: float, extra: dict[str, Any]) -> dict[str, Any]:
        per_task = {
            t: {
                "attempts": self.attempts[t],
                "successes": self.successes[t],
                "success_rate": (self.successes[t] / self.attempts[t]) if self.attempts[t] else None,
                "mean_steps": float(np.mean(self.skill_steps[t])) if self.skill_steps[t] else None,
            }
            for t in self.tasks
        }
        hist = np.bincount(self.completed_per_episode, minlength=len(self.tasks) + 1).tolist()
        return {
            **extra,
            "episodes": self.episodes,
            "steps": self.steps,
            "mean_episode_steps": self.steps / max(self.episodes, 1),
            "per_task": per_task,
            "episodes_by_tasks_completed": hist,
            "failures": len(self.failures),
            "failed_attempts": self.failures[:200],
            "wall_time_s": wall,
            "steps_per_s": self.steps / max(wall, 1e-9),
            "episodes_index": self.records,
        }


def collect_dataset(
    out: str | os.PathLike = DEFAULT_DATASET_ID,
    episodes: int = DEFAULT_EPISODES,
    tasks: Sequence[str] = DEFAULT_TASKS,
    seed: int = 0,
    workers: int = 1,
    episode_steps: int | None = None,
    force: bool = False,
    progress: bool = True,
    config: PlayConfig | None = None,
    profile: str | None = None,
) -> dict[str, Any]:
    """Generate ``episodes`` scripted play episodes and write them as a Minari dataset.

    :param out: a Minari id (under ``MINARI_DATASETS_PATH``) or a directory path.
    :param workers: processes generating episodes (the data is identical for any count).
    :param force: replace an existing dataset at ``out``.
    :param progress: show a rich progress bar (off a terminal: a line every ~10 % of the episodes) and the
        summary table; the one-line summary is printed either way.
    :param episode_steps: episode length (default: the profile's).
    :param config: overrides ``profile``, ``tasks`` and ``episode_steps`` when given.
    :param profile: play profile in :data:`PLAY_PROFILES` (default: ``out``'s version, see
        :func:`profile_for`: ``helios/kitchen-scripted-v1`` regenerates the v1 data).
    :return: the summary (also saved as ``collect_summary.json`` beside ``data/``).
    """
    check_collect_counts(episodes, workers)
    if config is None:
        profile = profile_for(out) if profile is None else profile
        config = play_config(profile, tasks=tasks, episode_steps=episode_steps)
    config = check_config(config)
    summary = write_play_dataset(
        out,
        force=force,
        make_env=lambda: make_play_env(config.tasks, config.episode_steps),
        code_permalink="sb3_helios/data/kitchen_collect.py",
        algorithm_name="sb3-helios scripted play (DLS Cartesian controller)",
        description=_description(config),
        requirements=["gymnasium-robotics>=1.4,<1.5", "mujoco>=3.3,<3.12"],
        episodes=generate_episodes(int(episodes), int(seed), config, int(workers)),
        total=episodes,
        episode_metadata=_episode_metadata,
        stats=_Stats(played_tasks(config)),
        summary_fields={
            "seed": int(seed),
            "workers": int(workers),
            "profile": config.pace,
            "config": {**asdict(config), "tasks": list(config.tasks)},
        },
        progress=progress,
        progress_description="collecting play episodes",
    )
    if progress:
        print_summary(summary)
    else:  # the summary's last line, without the table: a log still says what was made
        print(summary_line(summary), flush=True)
    return summary


def _episode_metadata(ep: EpisodeResult) -> dict[str, Any]:
    """An episode's attributes in the dataset: the tasks it attempted and completed (JSON lists)."""
    return {"tasks_attempted": json.dumps(ep.attempted), "tasks_completed": json.dumps(ep.completed)}


def played_tasks(config: PlayConfig) -> list[str]:
    """The tasks ``config``'s episodes attempt: its goals, then any other task its plans name (in the env's order)."""
    named = {t for plan in config.plans or () for t in plan}
    return list(config.tasks) + [t for t in KITCHEN_TASKS if t in named and t not in config.tasks]


def _description(config: PlayConfig) -> str:
    """The dataset's Minari description: what the episodes play and score."""
    pace = f"script pace {config.pace}, {config.episode_steps}-step episodes."
    if config.plans is not None:
        return (
            f"Scripted play in FrankaKitchen-v1 like D4RL kitchen-mixed: each episode plays one of "
            f"{len(set(config.plans))} four-task plans in full (none of them the goal chain); goals and "
            f"rewards: {', '.join(config.tasks)}; randomised skills, action noise, explore motion; " + pace
        )
    return (
        f"Scripted multi-task play in FrankaKitchen-v1 (tasks: {', '.join(config.tasks)}); "
        "random task subsets and orders, randomised skills, action noise, explore motion; " + pace
    )


def print_summary(summary: dict[str, Any]) -> None:
    """Print the collection summary as a rich table."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{summary['dataset_id']}: {summary['episodes']} episodes, {summary['steps']} steps")
    for col in ("task", "attempts", "successes", "success rate", "mean steps"):
        table.add_column(col, justify="left" if col == "task" else "right")
    for task, row in summary["per_task"].items():
        rate = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f}%"
        steps = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.0f}"
        table.add_row(task, str(row["attempts"]), str(row["successes"]), rate, steps)
    console = Console()
    console.print(table)
    print(summary_line(summary), flush=True)  # one line, not wrapped to the console's width


def summary_line(summary: dict[str, Any]) -> str:
    """The collection in one line: episodes, steps, failed attempts, tasks completed, wall time, where it went."""
    return (
        f"{summary['dataset_id']}: {summary['episodes']} episodes, {summary['steps']} steps  |  failed attempts: "
        f"{summary['failures']}  |  episodes by #tasks completed: {summary['episodes_by_tasks_completed']}  |  wall "
        f"{summary['wall_time_s']:.1f} s ({summary['steps_per_s']:.0f} steps/s, {summary['workers']} worker(s))  |  "
        f"{summary['path']}"
    )


def ensure_default_dataset(
    episodes: int = DEFAULT_EPISODES,
    dataset_id: str = DEFAULT_DATASET_ID,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
) -> str:
    """Return ``dataset_id``, generating the default scripted dataset under MINARI_DATASETS_PATH once.

    :param workers: defaults to the number of CPUs (at most 4).
    """
    _, path, _ = resolve_output(dataset_id)
    if dataset_exists(path):
        return dataset_id
    workers = workers or max(1, min(4, os.cpu_count() or 1))
    collect_dataset(dataset_id, episodes=episodes, seed=seed, workers=workers, progress=progress)
    return dataset_id
