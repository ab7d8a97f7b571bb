"""PointMaze: the target task's env, the grid planner and PD controller, and the scripted play dataset."""

from __future__ import annotations

import itertools
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.minari_data import load_episodes
from sb3_helios.data.minari_io import SUMMARY_FILENAME
from sb3_helios.data.pointmaze_play import (
    MazePlayConfig,
    collect_pointmaze_dataset,
    grid_distances,
    grid_path,
    make_maze_play_env,
    open_cells,
    play_episode,
    reach_goal,
)
from sb3_helios.envs.pointmaze import (
    TARGET_EPISODE_STEPS,
    TARGET_GOAL,
    TARGET_START,
    large_maze_map,
    make_pointmaze_env,
    target_maze_map,
)

warnings.filterwarnings("ignore", module="gymnasium")


@pytest.mark.parametrize("target", [True, False])
def test_flat_env_passes_sb3_check(target, monkeypatch):
    # SB3's checker takes an env whose unwrapped base has compute_reward for a GoalEnv and then
    # demands a Dict observation, so the flat view fails it whatever it is (as for the kitchen,
    # tests/test_skill_wrapper.py): the check runs on what the agent sees, the flat wrapper.
    import stable_baselines3.common.env_checker as sb3_checker

    monkeypatch.setattr(sb3_checker, "_is_goal_env", lambda e: hasattr(e, "compute_reward") and e is e.unwrapped)
    env = make_pointmaze_env(target=target)
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    check_env(env, warn=False)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (4,) and "success" in info


def test_target_cells_are_open_and_far_apart():
    maze_map = large_maze_map()
    cells = open_cells(maze_map)
    assert TARGET_START in cells and TARGET_GOAL in cells
    path = grid_path(maze_map, TARGET_START, TARGET_GOAL)
    assert path[0] == TARGET_START and path[-1] == TARGET_GOAL and len(path) - 1 >= 15
    assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 and b in cells for a, b in itertools.pairwise(path))
    # the farthest pair of the maze: no open cell is farther from the goal than the start
    assert grid_distances(maze_map, TARGET_GOAL).max() == len(path) - 1
    with pytest.raises(HeliosError, match="wall"):
        target_maze_map(start=(0, 0))


def test_target_env_starts_and_aims_at_the_target_cells():
    env = make_pointmaze_env(flat_observation=False)
    assert env.spec.max_episode_steps == TARGET_EPISODE_STEPS
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        maze = env.unwrapped.maze
        assert tuple(int(v) for v in maze.cell_xy_to_rowcol(obs["achieved_goal"])) == TARGET_START
        assert tuple(int(v) for v in maze.cell_xy_to_rowcol(obs["desired_goal"])) == TARGET_GOAL


def test_controller_reaches_the_target_goal():
    env = make_pointmaze_env()  # terminates on success, truncates at TARGET_EPISODE_STEPS
    for seed in range(2):
        steps = reach_goal(env, seed)
        assert steps is not None and steps <= TARGET_EPISODE_STEPS / 1.5, f"seed {seed}: {steps}"
        base = env.unwrapped
        assert np.linalg.norm(base.data.qpos[:2] - base.goal) <= 0.45
        assert base.maze.cell_xy_to_rowcol(base.goal).tolist() == list(TARGET_GOAL)


def test_play_episode_reaches_redrawn_goals_deterministically():
    env = make_maze_play_env()
    config = MazePlayConfig()
    ep = play_episode(env, 0, 123, config)
    assert ep.steps == config.episode_steps and ep.truncations[-1] and not ep.terminations.any()
    assert ep.observations["observation"].shape == (ep.steps + 1, 4) and ep.actions.shape == (ep.steps, 2)
    assert np.all(np.abs(ep.actions) <= 1.0)
    assert ep.goals_reached >= 2 and ep.timeouts == 0 and len(ep.goal_cells) == ep.goals_reached + 1
    assert len({tuple(g) for g in ep.observations["desired_goal"]}) == len(ep.goal_cells)
    assert int(ep.rewards.sum()) >= ep.goals_reached  # sparse reward where a goal was reached
    again = play_episode(env, 0, 123, config)
    np.testing.assert_array_equal(ep.actions, again.actions)
    np.testing.assert_array_equal(ep.observations["observation"], again.observations["observation"])


def test_collect_writes_a_loadable_dataset_independent_of_workers(tmp_path):
    config = MazePlayConfig(episode_steps=150)
    one = collect_pointmaze_dataset(tmp_path / "one", episodes=3, seed=5, progress=False, config=config)
    two = collect_pointmaze_dataset(tmp_path / "two", episodes=3, seed=5, workers=2, progress=False, config=config)
    assert one["episodes"] == 3 and one["steps"] == 450
    a = load_episodes(tmp_path / "one", obs_key="observation")
    b = load_episodes(tmp_path / "two", obs_key="observation")
    assert (a.obs_dim, a.action_dim, len(a), a.n_steps) == (4, 2, 3, 450)
    for x, y in zip(a.observations + a.actions, b.observations + b.actions):
        np.testing.assert_array_equal(x, y)
    saved = json.loads((tmp_path / "one" / SUMMARY_FILENAME).read_text())
    assert saved["episodes_index"] == two["episodes_index"]
    with pytest.raises(HeliosError, match="already holds a dataset"):
        collect_pointmaze_dataset(tmp_path / "one", episodes=3, seed=5, progress=False, config=config)


def test_bad_config_is_refused(tmp_path):
    with pytest.raises(HeliosError, match="waypoint_radius"):
        collect_pointmaze_dataset(tmp_path / "x", episodes=1, progress=False, config=MazePlayConfig(waypoint_radius=0.7))
    with pytest.raises(HeliosError, match="--episodes"):
        collect_pointmaze_dataset(tmp_path / "x", episodes=0, progress=False)


def test_ctrl_c_stops_a_collection_of_two_workers_in_one_line_and_leaves_nothing(tmp_path):
    """Ctrl-C reaches the whole process group: the workers ignore it (no traceback, no worker dying with the pool's
    queue lock, which once hung the parent's shutdown) and the parent stops them, says so, removes its staging folder."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path)}
    command = [sys.executable, "-m", "sb3_helios.cli", "collect", "--env", "PointMaze_Large-v3", "--out", "probe/ctrl-c-v0",
               "--episodes", "5000", "--workers", "2", "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not list((tmp_path / "probe").glob(".ctrl-c-v0.tmp-*")) and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(2.0)  # the workers spawned, importing or playing
        os.killpg(proc.pid, signal.SIGINT)
        try:
            output, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:  # it came in the milliseconds the workers start in (it is lost then): again
            os.killpg(proc.pid, signal.SIGINT)
            output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode != 0 and output.strip().splitlines() == ["interrupted"], output
    assert not list((tmp_path / "probe").glob(".ctrl-c-v0.tmp-*")) and not (tmp_path / "probe" / "ctrl-c-v0").exists()
