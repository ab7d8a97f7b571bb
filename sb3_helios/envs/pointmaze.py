"""PointMaze_Large-v3 factories: the long-horizon target task and the plain maze the play data comes from."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.observation import DictKeyObservation

POINTMAZE_ENV_ID = "PointMaze_Large-v3"
#: The target task's reset and goal cells (row, col) in the Large maze: the bottom-left and
#: bottom-right corners, the two open cells farthest apart (19 cells by the shortest grid path).
TARGET_START: tuple[int, int] = (7, 1)
TARGET_GOAL: tuple[int, int] = (7, 10)
#: Step limit of a target episode. The scripted controller (``data.pointmaze_play``, default
#: config) took 417-432 steps from start to goal over reset seeds 0-19 (mean 425; 416-428 without
#: action noise): the ball's speed is clipped to 5, i.e. 0.05 a step, and the path is ~19 m long.
#: 800 is ~1.85x the worst, and the env's own limit for the Large maze (bench/pointmaze_target_steps.py,
#: bench/results/pointmaze_target_steps.md).
TARGET_EPISODE_STEPS = 800


def register_pointmaze() -> None:
    """Register gymnasium-robotics' environments (idempotent)."""
    if POINTMAZE_ENV_ID not in gym.registry:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)


def large_maze_map() -> list[list[int | str]]:
    """A fresh copy of gymnasium-robotics' ``LARGE_MAZE`` layout (1 = wall, 0 = open)."""
    from gymnasium_robotics.envs.maze.maps import LARGE_MAZE

    return copy.deepcopy(LARGE_MAZE)


def target_maze_map(start: tuple[int, int] = TARGET_START, goal: tuple[int, int] = TARGET_GOAL) -> list[list[int | str]]:
    """The Large maze with ``"r"`` at ``start`` and ``"g"`` at ``goal``, so every reset starts and aims there."""
    maze_map = large_maze_map()
    for name, (row, col) in (("start", start), ("goal", goal)):
        if not (0 <= row < len(maze_map) and 0 <= col < len(maze_map[0])) or maze_map[row][col] == 1:
            raise HeliosError(f"the target {name} cell {(row, col)} is outside the Large maze or a wall; pick an open cell")
    if tuple(start) == tuple(goal):
        raise HeliosError(f"the target start and goal are the same cell {tuple(start)}; pick two different open cells")
    maze_map[start[0]][start[1]] = "r"
    maze_map[goal[0]][goal[1]] = "g"
    return maze_map


def make_pointmaze_env(
    max_episode_steps: int = TARGET_EPISODE_STEPS,
    target: bool = True,
    flat_observation: bool = True,
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Make PointMaze_Large-v3: with ``target`` the fixed far start/goal task, else the plain random-goal maze.

    The target task is episodic (``continuing_task=False``: success ends the episode) with the
    env's sparse reward; without ``target`` the env's defaults stand (random start and goal each
    reset, continuing), which the play collector drives. ``info["success"]`` is the env's own.
    With ``flat_observation`` the obs is the 4-D ``observation`` vector (x, y, vx, vy) as float32.

    :param kwargs: passed to the env (e.g. ``reward_type``, ``continuing_task``, ``maze_map``).
    """
    register_pointmaze()
    if int(max_episode_steps) <= 0:
        raise HeliosError(f"max_episode_steps must be > 0, got {max_episode_steps}")
    if target:
        kwargs.setdefault("maze_map", target_maze_map())
        kwargs.setdefault("continuing_task", False)
    env = gym.make(POINTMAZE_ENV_ID, max_episode_steps=int(max_episode_steps), render_mode=render_mode, **kwargs)
    if flat_observation:
        env = DictKeyObservation(env)
    return env


#: ``--env-kwargs`` keys of :func:`make_pointmaze_env` (the env's own and the factory's).
POINTMAZE_KWARGS: tuple[str, ...] = ("max_episode_steps", "target", "reward_type", "continuing_task", "reset_target",
                                     "maze_map", "position_noise_range", "width", "height", "camera_id")  # fmt: skip


def check_pointmaze_kwargs(env_kwargs: Mapping[str, Any], name: str = "--env-kwargs") -> dict[str, Any]:
    """Known PointMaze kwargs with sensible values (one line naming the bad key or value)."""
    from sb3_helios.common.validate import is_number, is_whole

    kwargs = dict(env_kwargs)
    unknown = sorted(set(kwargs) - set(POINTMAZE_KWARGS))
    if unknown:
        raise HeliosError(f"unknown {name} key(s) {unknown}; valid keys: {', '.join(POINTMAZE_KWARGS)}")
    for key in ("target", "continuing_task", "reset_target"):
        if key in kwargs and not isinstance(kwargs[key], bool):
            raise HeliosError(f"{name} {key} must be True or False; got {kwargs[key]!r}")
    if "reward_type" in kwargs and kwargs["reward_type"] not in ("sparse", "dense"):
        raise HeliosError(f"{name} reward_type must be 'sparse' or 'dense'; got {kwargs['reward_type']!r}")
    if "position_noise_range" in kwargs and not (
        is_number(kwargs["position_noise_range"]) and kwargs["position_noise_range"] >= 0
    ):
        raise HeliosError(f"{name} position_noise_range must be a number >= 0; got {kwargs['position_noise_range']!r}")
    for key in ("max_episode_steps", "width", "height"):
        if key in kwargs and not (is_whole(kwargs[key]) and kwargs[key] >= 1):
            raise HeliosError(f"{name} {key} must be a whole number >= 1; got {kwargs[key]!r}")
        if key in kwargs:
            kwargs[key] = int(kwargs[key])
    return kwargs
