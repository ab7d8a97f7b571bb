"""FrankaKitchen-v1 factories: the task lists and the flat-observation view SB3 needs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_helios.common.errors import HeliosError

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


class KitchenObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Expose only the ``observation`` vector of a dict-observation env, as float32.

    SB3 refuses nested dict spaces; the goals of FrankaKitchen-v1 are constant, and the
    skill model trains on the same vector, so this is the view every learner sees.
    """

    def __init__(self, env: gym.Env, key: str = "observation") -> None:
        gym.utils.RecordConstructorArgs.__init__(self, key=key)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or key not in space.spaces:
            raise HeliosError(f"KitchenObservation needs a Dict observation space with key {key!r}; got {space}")
        inner = space[key]
        self.key = key
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=inner.shape, dtype=np.float32)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return np.array(observation[self.key], dtype=np.float32)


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
