"""Shared fixtures: tiny real Minari datasets built on disk under pytest's tmp dirs.

``minari_env(root)`` points ``MINARI_DATASETS_PATH`` at ``root`` for a block;
``write_minari_dataset`` writes episodes with ``minari.create_dataset_from_buffers``.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from sb3_helios.common.io import temporary_env


@dataclass
class MinariFixture:
    """A Minari dataset on disk: its root (for ``MINARI_DATASETS_PATH``), id and directory."""

    root: Path
    dataset_id: str

    @property
    def path(self) -> Path:
        """The dataset directory (holding ``data/``)."""
        return self.root / self.dataset_id


def minari_env(root: Path) -> contextlib.AbstractContextManager[None]:
    """Set ``MINARI_DATASETS_PATH`` to ``root`` inside the block (restored afterwards)."""
    return temporary_env("MINARI_DATASETS_PATH", str(root))


def _stack(items: list[Any]) -> Any:
    if isinstance(items[0], dict):
        return {k: _stack([it[k] for it in items]) for k in items[0]}
    return np.stack(items)


def write_minari_dataset(
    root: Path,
    dataset_id: str,
    episodes: Sequence[tuple[Any, np.ndarray]],
    env: gym.Env | None = None,
    observation_space: gym.spaces.Space | None = None,
    action_space: gym.spaces.Space | None = None,
) -> MinariFixture:
    """Write ``episodes`` (observations with T+1 rows or a dict of such, actions (T, A)) as a Minari dataset."""
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for i, (obs, actions) in enumerate(episodes):
        steps = len(actions)
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=np.asarray(actions),
                rewards=[0.0] * steps,
                terminations=[False] * steps,
                truncations=[False] * (steps - 1) + [True],
            )
        )
    with minari_env(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # minari warns about missing authors etc.
        kwargs = (
            {"env": env}
            if env is not None
            else {
                "observation_space": observation_space,
                "action_space": action_space,
            }
        )
        minari.create_dataset_from_buffers(dataset_id, buffers, algorithm_name="tests", **kwargs)
    return MinariFixture(Path(root), dataset_id)


def synthetic_episodes(
    n_episodes: int = 12, length: int = 60, segment: int = 10, seed: int = 0, noise: float = 0.02
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Flat-Box episodes built from 3 distinct action patterns, one per ``segment`` steps.

    Observations (6-D): a 2-D position integrating the actions, the phase within the
    segment (sin, cos) and two constant features; actions (2-D) follow the pattern:
    0 = constant (+0.8, -0.5), 1 = constant (-0.6, +0.7), 2 = a circle of radius 0.5.
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_episodes):
        pos = rng.normal(0, 0.1, 2)
        obs, acts = [], []
        for t in range(length):
            if t % segment == 0:
                pattern = rng.integers(3)
            phase = 2 * np.pi * (t % segment) / segment
            obs.append(np.r_[pos, np.sin(phase), np.cos(phase), 1.0, -1.0])
            if pattern == 0:
                a = np.array([0.8, -0.5])
            elif pattern == 1:
                a = np.array([-0.6, 0.7])
            else:
                a = 0.5 * np.array([np.cos(phase), np.sin(phase)])
            a = np.clip(a + rng.normal(0, noise, 2), -1, 1)
            acts.append(a)
            pos = pos + 0.05 * a
        phase = 2 * np.pi * (length % segment) / segment
        obs.append(np.r_[pos, np.sin(phase), np.cos(phase), 1.0, -1.0])
        out.append((np.asarray(obs, dtype=np.float32), np.asarray(acts, dtype=np.float32)))
    return out


def synthetic_spaces(obs_dim: int = 6, action_dim: int = 2) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    return (
        gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
        gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32),
    )


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory: pytest.TempPathFactory) -> MinariFixture:
    """12 flat-Box episodes of 60 steps made of 3 known action patterns (Minari, on disk)."""
    obs_space, act_space = synthetic_spaces()
    root = tmp_path_factory.mktemp("minari_synthetic")
    return write_minari_dataset(root, "tests/synthetic-v0", synthetic_episodes(), None, obs_space, act_space)


@pytest.fixture(scope="session")
def kitchen_dataset(tmp_path_factory: pytest.TempPathFactory) -> MinariFixture:
    """4 short real FrankaKitchen-v1 episodes (dict observations) with smooth random actions."""
    from sb3_helios.envs.kitchen import make_kitchen_env

    root = tmp_path_factory.mktemp("minari_kitchen")
    warnings.filterwarnings("ignore", message=".*share an object.*")  # gymnasium's passive checker
    env = make_kitchen_env(max_episode_steps=40, flat_observation=False)
    rng = np.random.default_rng(0)
    episodes = []
    for e, steps in enumerate((24, 30, 18, 26)):
        obs, _ = env.reset(seed=e)
        observations, actions = [copy.deepcopy(obs)], []
        action = np.zeros(9)
        for _ in range(steps):
            action = np.clip(0.8 * action + 0.4 * rng.uniform(-1, 1, 9), -1, 1)
            obs, *_ = env.step(action)
            observations.append(copy.deepcopy(obs))
            actions.append(action.copy())
        episodes.append((_stack(observations), np.asarray(actions)))
    fixture = write_minari_dataset(root, "tests/kitchen-random-v0", episodes, env=env)
    env.close()
    return fixture


@pytest.fixture
def make_minari_dataset(tmp_path: Path) -> Any:
    """A function writing episodes ``[(obs, actions), ...]`` as a Minari dataset under ``tmp_path``.

    Flat observations get Box spaces of the right sizes unless ``env`` or spaces are given.
    """
    root = tmp_path / "minari"

    def make(
        dataset_id: str,
        episodes: Sequence[tuple[Any, np.ndarray]],
        env: gym.Env | None = None,
        observation_space: gym.spaces.Space | None = None,
        action_space: gym.spaces.Space | None = None,
    ) -> MinariFixture:
        if env is None and observation_space is None:
            observation_space, default_actions = synthetic_spaces(
                np.asarray(episodes[0][0]).shape[1], np.asarray(episodes[0][1]).shape[1]
            )
            action_space = action_space or default_actions
        return write_minari_dataset(root, dataset_id, episodes, env, observation_space, action_space)

    return make


# ----------------------------------------------------------------------------------------------
# Phase II (skill wrapper, HeliosSAC): a tiny SkillModel and a small non-kitchen env.


class ToySkillEnv(gym.Env):
    """A 4-D point env for skill-wrapper tests: obs (x0, x1, t / 10, 1), x += 0.1 a, dense reward.

    :param terminate_at: terminate at this env step (None: never; pair it with a TimeLimit).
    :param task_steps: env step -> task name reported in ``info["step_task_completions"]``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        terminate_at: int | None = None,
        task_steps: dict[int, str] | None = None,
        obs_dim: int = 4,
        action_dim: int = 2,
        action_bound: float = 1.0,
    ) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-action_bound, action_bound, (action_dim,), np.float32)
        self.terminate_at = terminate_at
        self.task_steps = dict(task_steps or {})
        self._x = np.zeros(2)
        self._t = 0

    def _obs(self) -> np.ndarray:
        out = np.zeros(self.observation_space.shape, np.float32)
        out[:4] = [self._x[0], self._x[1], self._t / 10.0, 1.0]
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._x = self.np_random.uniform(-1, 1, 2)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        self._x = self._x + 0.1 * action[:2]
        self._t += 1
        reward = float(-np.sum(self._x**2) + 0.1 * action[0])
        terminated = self.terminate_at is not None and self._t >= self.terminate_at
        info = {"t": self._t}
        if self._t in self.task_steps:
            info["step_task_completions"] = [self.task_steps[self._t]]
        return self._obs(), reward, terminated, False, info


def make_tiny_skill_model(
    obs_dim: int = 59, action_dim: int = 9, latent_dim: int = 4, horizon: int = 3, seed: int = 0, squash_actions: bool = True
) -> Any:
    """A tiny SkillModel with non-trivial weights, BatchNorm statistics and observation normalisation."""
    import torch

    from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

    torch.manual_seed(seed)
    cfg = SkillNetConfig(
        hidden_size=16, latent_dim=latent_dim, horizon=horizon, decoder_layers=1, prior_layers=1, squash_actions=squash_actions
    )
    model = SkillModel(obs_dim, action_dim, cfg)
    gen = torch.Generator().manual_seed(seed)
    model.set_obs_normalization(torch.rand(obs_dim, generator=gen) * 0.1, 0.5 + torch.rand(obs_dim, generator=gen))
    model.train()
    with torch.no_grad():  # a few batches move the BatchNorm running statistics off their defaults
        for _ in range(5):
            obs = torch.randn(64, obs_dim, generator=gen)
            model.prior(obs)
            model.decoder(obs, torch.randn(64, latent_dim, generator=gen))
    return model.eval()


@pytest.fixture
def tiny_skill_model() -> Any:
    """A kitchen-sized (59-D obs, 9-D actions) tiny SkillModel: nz = 4, L = 3."""
    return make_tiny_skill_model()


@pytest.fixture
def toy_skill_model() -> Any:
    """A tiny SkillModel for :class:`ToySkillEnv` (4-D obs, 2-D actions): nz = 3, L = 3."""
    return make_tiny_skill_model(obs_dim=4, action_dim=2, latent_dim=3, horizon=3)


@pytest.fixture
def make_skill_model() -> Any:
    """The factory :func:`make_tiny_skill_model` (dims, nz, L, seed, squash_actions)."""
    return make_tiny_skill_model


@pytest.fixture
def make_toy_env() -> Any:
    """The class :class:`ToySkillEnv` (terminate_at, task_steps, obs_dim, action_dim, action_bound)."""
    return ToySkillEnv


@pytest.fixture(scope="session")
def gl_backend() -> str:
    """A MuJoCo GL backend that renders here: skipped without one, failed instead where HELIOS_REQUIRE_RENDER=1 (CI)."""
    import os

    from sb3_helios.common.errors import HeliosError
    from sb3_helios.common.gl import find_gl_backend, use_gl_backend

    try:
        backend = find_gl_backend()
    except HeliosError as exc:
        if os.environ.get("HELIOS_REQUIRE_RENDER") == "1":
            pytest.fail(f"HELIOS_REQUIRE_RENDER=1, yet {exc}")
        pytest.skip(f"no MuJoCo GL backend on this machine ({exc})")
    use_gl_backend(backend)
    return backend
