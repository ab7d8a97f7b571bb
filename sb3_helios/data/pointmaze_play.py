"""Scripted play data for PointMaze_Large-v3, written as a Minari dataset (no download).

Made the way Minari's (and D4RL's) pointmaze datasets were: a planner over the maze grid
(breadth-first shortest paths between open cells) gives the cell centres to pass, and a PD
controller drives the ball from waypoint to waypoint (``clip(kp * (waypoint - pos) - kd * vel
+ noise, -1, 1)``, the next waypoint once within ``waypoint_radius``), the last waypoint being
the goal itself. Each episode starts where the env's reset puts it (a random open cell, with the
env's position noise) aiming at the env's random first goal; whenever a goal is reached a new one
is drawn uniformly among the other open cells, so the data is unstructured goal-to-goal play
with no task in it. The dataset keeps the env's own Dict observation space (``observation``
(x, y, vx, vy), ``achieved_goal``, ``desired_goal``) and Box(-1, 1, (2,)) actions; the Phase I
models read its ``observation`` entry. Its eval env is the target task of
:func:`sb3_helios.envs.pointmaze.make_pointmaze_env` (the fixed far start/goal pair).

Output layout, seeds and checksums are those of every collector (:mod:`sb3_helios.data.minari_io`,
:mod:`sb3_helios.data.play_pool`): ``out`` is a Minari id or a directory, ``collect_summary.json``
and ``checksums.sha256`` lie beside ``data/``, and episode ``i`` is reset with
``episode_seed(seed, i)``, which also seeds its noise and goal draws, so a dataset regenerates
exactly from its seed with any worker count.
Episode metadata (``goals_reached``, an int, and ``goal_cells``, a JSON list of the (row, col)
goals in the order drawn) is in the episode attributes; per-step infos hold the env's
``success`` (the ball within 0.45 of the goal it was aiming at).
"""

from __future__ import annotations

import json
import os
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.minari_io import PlayedEpisode, check_collect_counts, write_play_dataset
from sb3_helios.data.play_pool import episode_seed, generate_in_order
from sb3_helios.domains import domain_by_name
from sb3_helios.envs.pointmaze import POINTMAZE_ENV_ID, make_pointmaze_env

DEFAULT_POINTMAZE_DATASET_ID = domain_by_name("pointmaze").dataset_id
#: 500 episodes of 800 steps (the env's own limit): 400 k steps, ~2,100 goals reached (~4 an episode,
#: ~160 steps a goal), ~1 min on one core. D4RL/pointmaze/large-v2 has 1 M steps; the 46-cell maze
#: has only 96 directed passages between cells, and 400 k steps cross each ~170 times on average
#: (measured on 20 episodes: 662 crossings in 16 k steps, 4 of 96 passages not yet crossed), which
#: is what ~10-step skill windows need; 1 M would cost 2.5x the pretraining epoch for the same moves.
DEFAULT_POINTMAZE_EPISODES = 500
Cell = tuple[int, int]
_MOVES: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True)
class MazePlayConfig:
    """How maze play episodes are generated.

    :param episode_steps: step limit of an episode (the env's own ``max_episode_steps`` for the Large maze).
    :param action_noise: std of the Gaussian noise added to each action before clipping.
    :param kp: proportional gain on the distance to the waypoint.
    :param kd: damping gain on the ball's velocity.
    :param waypoint_radius: distance to a cell-centre waypoint at which the next one is taken.
    :param goal_timeout: steps after which an unreached goal counts as failed and a new one is drawn (the
        farthest pair of cells takes ~430 steps: the ball's speed is clipped to 5, i.e. 0.05 a step).
    """

    episode_steps: int = 800
    action_noise: float = 0.5
    kp: float = 10.0
    kd: float = 1.0
    waypoint_radius: float = 0.3
    goal_timeout: int = 600


def check_maze_config(config: MazePlayConfig) -> MazePlayConfig:
    """Validate ``config``: positive lengths and gains, a radius inside a cell."""
    if int(config.episode_steps) <= 0:
        raise HeliosError(f"--episode-steps must be > 0, got {config.episode_steps}")
    if int(config.goal_timeout) <= 0:
        raise HeliosError(f"goal_timeout must be > 0, got {config.goal_timeout}")
    if config.action_noise < 0 or config.kp <= 0 or config.kd < 0:
        raise HeliosError(f"action_noise and kd must be >= 0 and kp > 0, got {config.action_noise}, {config.kd}, {config.kp}")
    if not 0 < config.waypoint_radius < 0.5:
        raise HeliosError(f"waypoint_radius must be in (0, 0.5) (a cell is 1 wide), got {config.waypoint_radius}")
    return MazePlayConfig(
        episode_steps=int(config.episode_steps),
        action_noise=float(config.action_noise),
        kp=float(config.kp),
        kd=float(config.kd),
        waypoint_radius=float(config.waypoint_radius),
        goal_timeout=int(config.goal_timeout),
    )


# --- planner ---------------------------------------------------------------------------
def open_cells(maze_map: Sequence[Sequence[int | str]]) -> list[Cell]:
    """The maze's open (non-wall) cells, row by row."""
    return [(r, c) for r, row in enumerate(maze_map) for c, v in enumerate(row) if v != 1]


def grid_distances(maze_map: Sequence[Sequence[int | str]], goal: Cell) -> np.ndarray:
    """Shortest 4-connected path length from every cell to ``goal`` (-1 for walls and unreachable cells)."""
    rows, cols = len(maze_map), len(maze_map[0])
    goal = (int(goal[0]), int(goal[1]))
    if not (0 <= goal[0] < rows and 0 <= goal[1] < cols) or maze_map[goal[0]][goal[1]] == 1:
        raise HeliosError(f"cell {goal} is outside the maze or a wall; plan to an open cell")
    dist = np.full((rows, cols), -1, dtype=np.int64)
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in _MOVES:
            n = (r + dr, c + dc)
            if 0 <= n[0] < rows and 0 <= n[1] < cols and maze_map[n[0]][n[1]] != 1 and dist[n] < 0:
                dist[n] = dist[r, c] + 1
                queue.append(n)
    return dist


def grid_path(maze_map: Sequence[Sequence[int | str]], start: Cell, goal: Cell) -> list[Cell]:
    """A shortest path of cells from ``start`` to ``goal``, both included (ties broken in a fixed order)."""
    dist = grid_distances(maze_map, goal)
    cell = (int(start[0]), int(start[1]))
    if not (0 <= cell[0] < dist.shape[0] and 0 <= cell[1] < dist.shape[1]) or dist[cell] < 0:
        raise HeliosError(f"no path from cell {cell} to {tuple(goal)} in the maze; start from an open, connected cell")
    path = [cell]
    while dist[cell] > 0:
        r, c = cell
        cell = next(
            (r + dr, c + dc)
            for dr, dc in _MOVES
            if 0 <= r + dr < dist.shape[0] and 0 <= c + dc < dist.shape[1] and dist[r + dr, c + dc] == dist[cell] - 1
        )
        path.append(cell)
    return path


class WaypointController:
    """PD control of the ball along the grid planner's waypoints to a goal position.

    :param maze: the env's ``unwrapped.maze`` (its map and its cell <-> xy conversions).
    """

    def __init__(self, maze: Any, config: MazePlayConfig = MazePlayConfig()) -> None:
        self.maze = maze
        self.config = config
        self.goal = np.zeros(2)
        self.path: list[Cell] = []
        self.waypoints: list[np.ndarray] = []
        self.index = 0

    def cell(self, xy: np.ndarray) -> Cell:
        """The (row, col) cell holding the point ``xy``."""
        row, col = self.maze.cell_xy_to_rowcol(np.asarray(xy, dtype=np.float64))
        return int(row), int(col)

    def set_goal(self, goal: np.ndarray, pos: np.ndarray) -> None:
        """Plan from the ball's cell to ``goal``: the centres of the cells in between, then the goal itself."""
        self.goal = np.array(goal, dtype=np.float64)
        self._plan(pos)

    def _plan(self, pos: np.ndarray) -> None:
        self.path = grid_path(self.maze.maze_map, self.cell(pos), self.cell(self.goal))
        centres = [np.asarray(self.maze.cell_rowcol_to_xy(np.array(c)), dtype=np.float64) for c in self.path[1:-1]]
        self.waypoints = [*centres, self.goal]
        self.index = 0

    def action(self, pos: np.ndarray, vel: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """``clip(kp * (waypoint - pos) - kd * vel + noise, -1, 1)``; replans if noise pushed the ball off its path."""
        pos = np.asarray(pos, dtype=np.float64)
        # Waypoint k is the centre of path[k + 1]: on track, the ball is in path[k] or path[k + 1].
        if self.cell(pos) not in self.path[self.index : self.index + 2]:
            self._plan(pos)
        last = len(self.waypoints) - 1
        while self.index < last and np.linalg.norm(self.waypoints[self.index] - pos) < self.config.waypoint_radius:
            self.index += 1
        action = self.config.kp * (self.waypoints[self.index] - pos) - self.config.kd * np.asarray(vel, dtype=np.float64)
        if noise is not None:
            action = action + noise
        return np.clip(action, -1.0, 1.0)


def reach_goal(env: gym.Env, seed: int, config: MazePlayConfig = MazePlayConfig(), noise: bool = True) -> int | None:
    """Reset ``env`` with ``seed`` and drive the ball to the env's goal; the steps it took, or None if the episode ended first.

    Works with the flat and the dict observation (the state is read off the unwrapped env).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    env.reset(seed=int(seed))
    base = env.unwrapped
    controller = WaypointController(base.maze, config)
    controller.set_goal(base.goal, base.data.qpos[:2])
    limit = getattr(env.spec, "max_episode_steps", None) or 10_000  # no time limit: give up after 10 k steps
    for step in range(1, int(limit) + 1):
        eps = rng.normal(0.0, config.action_noise, size=2) if noise and config.action_noise > 0 else None
        action = controller.action(base.data.qpos[:2], base.data.qvel[:2], eps).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if info.get("success", False):
            return step
        if terminated or truncated:
            return None
    return None


# --- episodes --------------------------------------------------------------------------
@dataclass
class MazeEpisode(PlayedEpisode):
    """One generated maze play episode: Minari buffers plus the goals it drew and reached."""

    #: the (row, col) cells of the goals, in the order drawn (the last one may be unreached).
    goal_cells: list[Cell] = field(default_factory=list)
    #: steps each reached goal took.
    goal_steps: list[int] = field(default_factory=list)
    #: goals given up after ``goal_timeout`` steps.
    timeouts: int = 0

    @property
    def goals_reached(self) -> int:
        return len(self.goal_steps)


def make_maze_play_env(episode_steps: int = MazePlayConfig.episode_steps) -> gym.Env:
    """The plain Large maze (random start and first goal at each reset, continuing, dict observations)."""
    return make_pointmaze_env(max_episode_steps=episode_steps, target=False, flat_observation=False)


def _draw_goal(maze: Any, cells: Sequence[Cell], current: Cell, rng: np.random.Generator, noise_range: float) -> np.ndarray:
    """A goal in a random open cell other than ``current``, with the env's uniform position noise."""
    choices = [c for c in cells if c != current]
    row, col = choices[int(rng.integers(len(choices)))]
    xy = np.asarray(maze.cell_rowcol_to_xy(np.array([row, col])), dtype=np.float64)
    return xy + rng.uniform(-noise_range, noise_range, size=2) * maze.maze_size_scaling


def play_episode(env: gym.Env, index: int, seed: int, config: MazePlayConfig = MazePlayConfig()) -> MazeEpisode:
    """Generate one play episode in ``env`` (made by :func:`make_maze_play_env`).

    :param index: the episode's index (its Minari id).
    :param seed: reset seed; it also seeds the action noise and the goals drawn after the first.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    base = env.unwrapped
    maze = base.maze
    cells = open_cells(maze.maze_map)
    obs, info = env.reset(seed=int(seed))
    controller = WaypointController(maze, config)
    controller.set_goal(base.goal, obs["achieved_goal"])
    goal_cells = [controller.cell(base.goal)]
    keys = ("observation", "achieved_goal", "desired_goal")
    observations = {k: [np.array(obs[k], dtype=np.float64)] for k in keys}
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    terms: list[bool] = []
    truncs: list[bool] = []
    success = [bool(info.get("success", False))]
    goal_steps: list[int] = []
    timeouts, since_goal = 0, 0
    for _ in range(config.episode_steps):
        state = obs["observation"]
        noise = rng.normal(0.0, config.action_noise, size=2) if config.action_noise > 0 else None
        action = controller.action(state[:2], state[2:4], noise).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        since_goal += 1
        for k in keys:
            observations[k].append(np.array(obs[k], dtype=np.float64))
        actions.append(action)
        rewards.append(float(reward))
        terms.append(bool(terminated))
        truncs.append(bool(truncated))
        success.append(bool(info.get("success", False)))
        reached = success[-1]
        if reached:
            goal_steps.append(since_goal)
        if terminated or truncated:
            break
        if reached or since_goal >= config.goal_timeout:
            timeouts += int(not reached)
            pos = obs["achieved_goal"]
            base.goal = _draw_goal(maze, cells, controller.cell(pos), rng, float(base.position_noise_range))
            base.update_target_site_pos()
            controller.set_goal(base.goal, pos)
            goal_cells.append(controller.cell(base.goal))
            since_goal = 0
    if not truncs[-1] and not terms[-1]:
        truncs[-1] = True  # the env's time limit is the episode's: only a shorter config ends it here
    return MazeEpisode(
        index=int(index),
        seed=int(seed),
        observations={k: np.asarray(v) for k, v in observations.items()},
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.asarray(rewards, dtype=np.float64),
        terminations=np.asarray(terms, dtype=bool),
        truncations=np.asarray(truncs, dtype=bool),
        infos={"success": np.asarray(success, dtype=bool)},
        goal_cells=goal_cells,
        goal_steps=goal_steps,
        timeouts=timeouts,
    )


# --- workers ---------------------------------------------------------------------------
def _maze_env(config: MazePlayConfig) -> gym.Env:
    """A worker's env (module level: a spawned worker imports it)."""
    return make_maze_play_env(config.episode_steps)


def generate_maze_episodes(episodes: int, seed: int, config: MazePlayConfig, workers: int = 1) -> Iterator[MazeEpisode]:
    """Yield ``episodes`` maze play episodes in index order; the result does not depend on ``workers``."""
    jobs = [(i, episode_seed(seed, i)) for i in range(episodes)]
    return generate_in_order(_maze_env, play_episode, jobs, config, workers)


# --- output ----------------------------------------------------------------------------
class _MazeStats:
    """Running goal counts for the summary."""

    def __init__(self) -> None:
        self.episodes = 0
        self.steps = 0
        self.goals_drawn = 0
        self.timeouts = 0
        self.goal_steps: list[int] = []
        self.reached_per_episode: list[int] = []
        self.records: list[dict[str, Any]] = []

    def add(self, ep: MazeEpisode) -> None:
        self.episodes += 1
        self.steps += ep.steps
        self.goals_drawn += len(ep.goal_cells)
        self.timeouts += ep.timeouts
        self.goal_steps.extend(ep.goal_steps)
        self.reached_per_episode.append(ep.goals_reached)
        self.records.append(
            {
                "id": ep.index,
                "seed": ep.seed,
                "steps": ep.steps,
                "goals_reached": ep.goals_reached,
                "goal_timeouts": ep.timeouts,
                "goal_cells": [list(c) for c in ep.goal_cells],
            }
        )

    def summary(self, wall: float, extra: dict[str, Any]) -> dict[str, Any]:
        reached = len(self.goal_steps)
        per_episode = np.asarray(self.reached_per_episode, dtype=np.float64)
        return {
            **extra,
            "episodes": self.episodes,
            "steps": self.steps,
            "mean_episode_steps": self.steps / max(self.episodes, 1),
            "goals_drawn": self.goals_drawn,
            "goals_reached": reached,
            "goals_timed_out": self.timeouts,
            # the goal each episode was on when its steps ran out: neither reached nor failed
            "goals_unfinished": self.goals_drawn - reached - self.timeouts,
            "goal_success_rate": reached / max(reached + self.timeouts, 1),
            "goals_reached_per_episode": {
                "mean": float(per_episode.mean()) if per_episode.size else 0.0,
                "min": int(per_episode.min()) if per_episode.size else 0,
                "max": int(per_episode.max()) if per_episode.size else 0,
            },
            "mean_steps_per_goal": float(np.mean(self.goal_steps)) if self.goal_steps else None,
            "max_steps_per_goal": int(max(self.goal_steps)) if self.goal_steps else None,
            "wall_time_s": wall,
            "steps_per_s": self.steps / max(wall, 1e-9),
            "episodes_index": self.records,
        }


def _episode_metadata(ep: MazeEpisode) -> dict[str, Any]:
    """An episode's attributes in the dataset: the goals it reached and the goal cells it drew (a JSON list)."""
    return {"goals_reached": ep.goals_reached, "goal_cells": json.dumps([list(c) for c in ep.goal_cells])}


def maze_summary_line(summary: dict[str, Any]) -> str:
    """The collection in one line: episodes, steps, goals reached and failed, speed, where it went."""
    per_goal = summary["mean_steps_per_goal"]
    return (
        f"{summary['dataset_id']}: {summary['episodes']} episodes, {summary['steps']} steps  |  goals reached: "
        f"{summary['goals_reached']} ({summary['goals_reached_per_episode']['mean']:.1f} an episode, "
        f"{'-' if per_goal is None else f'{per_goal:.0f}'} steps a goal), timed out: {summary['goals_timed_out']}  |  "
        f"wall {summary['wall_time_s']:.1f} s ({summary['steps_per_s']:.0f} steps/s, {summary['workers']} worker(s))  |  "
        f"{summary['path']}"
    )


def collect_pointmaze_dataset(
    out: str | os.PathLike = DEFAULT_POINTMAZE_DATASET_ID,
    episodes: int = DEFAULT_POINTMAZE_EPISODES,
    seed: int = 0,
    workers: int = 1,
    force: bool = False,
    progress: bool = True,
    config: MazePlayConfig | None = None,
) -> dict[str, Any]:
    """Generate ``episodes`` scripted maze play episodes and write them as a Minari dataset.

    :param out: a Minari id (under ``MINARI_DATASETS_PATH``) or a directory path.
    :param workers: processes generating episodes (the data is identical for any count).
    :param force: replace an existing dataset at ``out``.
    :param progress: show a progress bar (off a terminal: a line every ~10 % of the episodes);
        the one-line summary is printed either way.
    :param config: how episodes are played (default :class:`MazePlayConfig`).
    :return: the summary (also saved as ``collect_summary.json`` beside ``data/``).
    """
    check_collect_counts(episodes, workers)
    config = check_maze_config(MazePlayConfig() if config is None else config)
    summary = write_play_dataset(
        out,
        force=force,
        make_env=lambda: make_maze_play_env(config.episode_steps),
        make_eval_env=lambda: make_pointmaze_env(target=True, flat_observation=False),
        code_permalink="sb3_helios/data/pointmaze_play.py",
        algorithm_name="sb3-helios scripted maze play (BFS grid planner + PD waypoint controller)",
        description=_description(config),
        requirements=["gymnasium-robotics>=1.4,<1.5", "mujoco>=3.3,<3.12"],
        episodes=generate_maze_episodes(int(episodes), int(seed), config, int(workers)),
        total=episodes,
        episode_metadata=_episode_metadata,
        stats=_MazeStats(),
        summary_fields={
            "env_id": POINTMAZE_ENV_ID,
            "seed": int(seed),
            "workers": int(workers),
            "config": asdict(config),
        },
        progress=progress,
        progress_description="collecting maze play episodes",
    )
    print(maze_summary_line(summary), flush=True)
    return summary


def _description(config: MazePlayConfig) -> str:
    """The dataset's Minari description: what the episodes play."""
    return (
        f"Scripted goal-to-goal play in {POINTMAZE_ENV_ID} (no task): a BFS planner over the maze grid and a PD "
        f"waypoint controller (kp {config.kp:g}, kd {config.kd:g}, Gaussian action noise std {config.action_noise:g}); "
        f"random start each episode, a new random goal cell on each arrival; {config.episode_steps}-step episodes."
    )
