"""Domain-independent env pieces: the flat view of a dict observation, success as a task, and the generic factory.

Any Gymnasium env goes through these when no domain registers its id (:func:`sb3_helios.domains.generic_domain`).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_helios.common.errors import HeliosError

#: The entry of a dict observation that holds the state (Gymnasium-Robotics' goal envs, D4RL's Minari data).
OBS_KEY = "observation"


class DictKeyObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Expose only the ``key`` vector of a dict-observation env, as float32.

    SB3 refuses nested dict spaces, and the skill model trains on the same vector the Minari data
    stores under ``observation``; goals that are constant for a task add nothing to it.
    """

    def __init__(self, env: gym.Env, key: str = OBS_KEY) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, key=key)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or key not in space.spaces:
            raise HeliosError(f"{type(self).__name__} needs a Dict observation space with key {key!r}; got {space}")
        inner = space[key]
        self.key = key
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=inner.shape, dtype=np.float32)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return np.array(observation[self.key], dtype=np.float32)


class SuccessInfo(gym.Wrapper):
    """Count success as the episode's one task: ``info['tasks_completed']`` is ``['success']`` from the first success on.

    Success is ``info['success']`` or ``info['is_success']`` (Gymnasium-Robotics, SB3's convention), kept
    once reached so an episode that succeeds and moves on still counts. Sits inside ``Monitor``, like
    the kitchen's :class:`~sb3_helios.envs.kitchen.SubtaskInfo`, with the same ``subtasks`` column.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._succeeded = False

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._succeeded = False
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._succeeded = self._succeeded or bool(info.get("success", info.get("is_success", False)))
        info["tasks_completed"] = ["success"] if self._succeeded else []
        info["subtasks"] = int(self._succeeded)
        return obs, reward, terminated, truncated, info


def make_generic_env(env_id: str, render_mode: str | None = None, flat_observation: bool = True, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id, **kwargs)``, seen through its ``observation`` entry when its observation is a dict.

    A kwarg the env does not take is refused in one line (``gym.make``'s TypeError names it).
    """
    if render_mode is not None:  # (only when asked: gym.make would hand render_mode=None to envs that take none)
        kwargs = {**kwargs, "render_mode": render_mode}
    try:
        env = gym.make(env_id, **kwargs)
    except TypeError as exc:
        raise HeliosError(f"{env_id} refused --env-kwargs {sorted(kwargs)}: {exc}") from None
    except (gym.error.Error, ModuleNotFoundError) as exc:
        raise HeliosError(f"cannot make {env_id!r}: {exc}") from None
    if flat_observation and isinstance(env.observation_space, gym.spaces.Dict):
        if OBS_KEY not in env.observation_space.spaces:
            env.close()
            raise HeliosError(
                f"{env_id} has dict observations without an {OBS_KEY!r} entry ({sorted(env.observation_space.spaces)}); "
                "wrap it to a flat Box (gymnasium.wrappers.FlattenObservation) and register that"
            )
        env = DictKeyObservation(env)
    return env


def check_generic_kwargs(env_kwargs: Mapping[str, Any], name: str = "--env-kwargs") -> dict[str, Any]:
    """Any kwargs (the env refuses unknown ones when made); ``max_episode_steps`` a whole number >= 1."""
    kwargs = dict(env_kwargs)
    steps = kwargs.get("max_episode_steps")
    if steps is not None:
        ok = isinstance(steps, numbers.Real) and not isinstance(steps, bool) and bool(np.isfinite(steps))
        ok = ok and float(steps) == int(steps) and steps >= 1
        if not ok:
            raise HeliosError(f"{name} max_episode_steps must be a whole number >= 1; got {steps!r}")
        kwargs["max_episode_steps"] = int(steps)
    return kwargs
