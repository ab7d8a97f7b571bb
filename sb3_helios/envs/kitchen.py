"""FrankaKitchen-v1 factories: the task lists and the flat-observation view SB3 needs."""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym

from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.observation import DictKeyObservation

KITCHEN_ENV_ID = "FrankaKitchen-v1"
#: All tasks FrankaKitchen-v1 knows, in the env's own spelling.
KITCHEN_TASKS: tuple[str, ...] = (
    "microwave",
    "kettle",
    "bottom burner",
    "top burner",
    "light switch",
    "slide cabinet",
    "hinge cabinet",
)
#: The long-horizon task of the paper (and the tasks of the default play data).
DEFAULT_TASKS: tuple[str, ...] = ("microwave", "kettle", "bottom burner", "light switch")
#: Tasks left out of the default play data, for zero-shot transfer.
ZERO_SHOT_TASKS: tuple[str, ...] = DEFAULT_TASKS + ("slide cabinet", "hinge cabinet", "top burner")
DEFAULT_MAX_EPISODE_STEPS = 280
#: Named subsets of the 59-D observation the skill networks may see (``net.obs_features``): robot joint
#: positions (0-8), joint velocities (9-17), object positions (18-38), object velocities (39-58).
OBS_FEATURE_SETS: dict[str, tuple[int, ...]] = {
    "kitchen_positions": tuple(range(0, 9)) + tuple(range(18, 39)),  # joint and object positions, no velocities
}


def register_kitchen() -> None:
    """Register gymnasium-robotics' environments (idempotent)."""
    if KITCHEN_ENV_ID not in gym.registry:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)


def validate_tasks(tasks: Sequence[str]) -> list[str]:
    """Return ``tasks`` as a list, refusing unknown or repeated names with the valid ones listed."""
    tasks = [str(t) for t in tasks]
    unknown = [t for t in tasks if t not in KITCHEN_TASKS]
    if unknown:
        raise HeliosError(f"unknown kitchen task(s) {unknown}; valid tasks are: {', '.join(KITCHEN_TASKS)}")
    if len(set(tasks)) != len(tasks):
        raise HeliosError(f"task list {tasks} names a task twice")
    if not tasks:
        raise HeliosError("the task list is empty; name at least one of: " + ", ".join(KITCHEN_TASKS))
    return tasks


#: The kitchen's flat view: its 59-D ``observation`` vector (the goals are constant for a task list).
KitchenObservation = DictKeyObservation


class SubtaskInfo(gym.Wrapper):
    """Add ``info['tasks_completed']`` (task names, as SkillActionWrapper reports them) and ``info['subtasks']`` (their number).

    FrankaKitchen-v1 hands out its ``episode_task_completions`` list by reference and clears it
    on reset, so an auto-resetting vec env would report none at the end of every episode; the
    copies survive. Sits inside ``Monitor``, whose CSV gets a ``subtasks`` column.
    """

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = list(info.get("episode_task_completions", ()))
        info["episode_task_completions"] = done
        info["tasks_completed"] = list(done)
        info["subtasks"] = len(done)
        return obs, reward, terminated, truncated, info


# --------------------------------------------------------------------------- --env-kwargs
#: Kitchen kwargs the factory sets itself or that would break the flat observation view.
_FACTORY_OWNED = {"self", "kwargs", "args", "tasks_to_complete", "render_mode", "observation_space", "model_path",
                  "flat_observation"}  # fmt: skip


def kitchen_kwarg_names() -> list[str]:
    """Every ``--env-kwargs`` key :func:`make_kitchen_env` accepts."""
    names = {"tasks", "max_episode_steps"}
    try:
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
        from gymnasium_robotics.envs.franka_kitchen.franka_env import FrankaRobot
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

        for cls in (KitchenEnv, FrankaRobot, MujocoEnv):
            names.update(inspect.signature(cls.__init__).parameters)
    except ImportError:  # another gymnasium-robotics layout: the keys known to work
        names.update({"terminate_on_tasks_completed", "remove_task_when_completed", "object_noise_ratio",
                      "robot_noise_ratio", "frame_skip"})  # fmt: skip
    return sorted(names - _FACTORY_OWNED)


def check_kitchen_kwargs(env_kwargs: Mapping[str, Any], name: str = "--env-kwargs") -> dict[str, Any]:
    """Known kitchen kwargs with sensible values, the task names checked by :func:`validate_tasks`."""
    from sb3_helios.common.validate import is_number, is_whole

    kwargs = dict(env_kwargs)
    valid = kitchen_kwarg_names()
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise HeliosError(f"unknown {name} key(s) {unknown}; valid keys: {', '.join(valid)}")
    for key in ("terminate_on_tasks_completed", "remove_task_when_completed"):
        if key in kwargs and not isinstance(kwargs[key], bool):
            raise HeliosError(f"{name} {key} must be True or False; got {kwargs[key]!r}")
    for key in ("object_noise_ratio", "robot_noise_ratio"):
        if key in kwargs and not (is_number(kwargs[key]) and kwargs[key] >= 0):
            raise HeliosError(f"{name} {key} must be a number >= 0; got {kwargs[key]!r}")
    for key in ("max_episode_steps", "frame_skip", "width", "height", "max_geom"):
        if key in kwargs and not (is_whole(kwargs[key]) and kwargs[key] >= 1):
            raise HeliosError(f"{name} {key} must be a whole number >= 1; got {kwargs[key]!r}")
    if "max_episode_steps" in kwargs:
        kwargs["max_episode_steps"] = int(kwargs["max_episode_steps"])
    if "tasks" in kwargs:
        tasks = kwargs["tasks"]
        kwargs["tasks"] = validate_tasks([tasks] if isinstance(tasks, str) else tasks)
    return kwargs


def make_kitchen_env(
    tasks: Sequence[str] = DEFAULT_TASKS,
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
    flat_observation: bool = True,
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Make FrankaKitchen-v1 with ``tasks``; with ``flat_observation`` the obs is the 59-D vector.

    :param kwargs: passed to the env (e.g. ``terminate_on_tasks_completed``).
    """
    register_kitchen()
    tasks = validate_tasks(tasks)
    env = gym.make(
        KITCHEN_ENV_ID,
        tasks_to_complete=tasks,
        max_episode_steps=int(max_episode_steps),
        render_mode=render_mode,
        **kwargs,
    )
    if flat_observation:
        env = KitchenObservation(env)
    return env
