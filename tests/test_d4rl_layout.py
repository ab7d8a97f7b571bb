"""The real data, for users who have it: a tiny dataset in the exact layout of Minari's ``D4RL/kitchen/mixed-v2``.

Its spaces hold goals only for the four target tasks, its env spec records 450-step episodes
with ``remove_task_when_completed=False`` and ``terminate_on_tasks_completed=False``, rewards
are per-step counts of satisfied tasks, and there are none of our per-step skill infos nor
episode seeds. ``pretrain``, ``train --algo bc`` and the skill replay must run on it by id.
"""

from __future__ import annotations

import copy
import importlib.util
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from sb3_helios.cli import main
from sb3_helios.common.io import temporary_env
from sb3_helios.envs.kitchen import DEFAULT_TASKS, register_kitchen
from sb3_helios.skills.skill_model import SkillModel

D4RL_ID = "D4RL/kitchen/mixed-v2"
ENV = "FrankaKitchen-v1"


def _stack(items):
    if isinstance(items[0], dict):
        return {k: _stack([it[k] for it in items]) for k in items[0]}
    return np.stack(items)


@pytest.fixture(scope="module")
def d4rl_mixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three short episodes written like ``D4RL/kitchen/mixed-v2`` (the root for ``MINARI_DATASETS_PATH``)."""
    import minari
    from minari.data_collector import EpisodeBuffer

    register_kitchen()
    root = tmp_path_factory.mktemp("minari_d4rl")
    warnings.filterwarnings("ignore", message=".*share an object.*")
    env = gym.make(
        ENV,
        tasks_to_complete=list(DEFAULT_TASKS),
        max_episode_steps=450,
        remove_task_when_completed=False,
        terminate_on_tasks_completed=False,
    )
    rng = np.random.default_rng(3)
    buffers = []
    for e, steps in enumerate((40, 33, 36)):
        obs, _ = env.reset(seed=100 + e)
        observations, actions, rewards = [copy.deepcopy(obs)], [], []
        action = np.zeros(9)
        for _ in range(steps):
            action = np.clip(0.8 * action + 0.4 * rng.uniform(-1, 1, 9), -1, 1)
            obs, reward, *_ = env.step(action)
            observations.append(copy.deepcopy(obs))
            actions.append(action.copy())
            rewards.append(float(reward))
        buffers.append(
            EpisodeBuffer(
                id=e,
                observations=_stack(observations),
                actions=np.asarray(actions),
                rewards=rewards,
                terminations=[False] * steps,
                truncations=[False] * (steps - 1) + [True],
            )
        )
    with temporary_env("MINARI_DATASETS_PATH", str(root)), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(D4RL_ID, buffers, env=env, algorithm_name="Human")
    env.close()
    return root


def test_the_fixture_has_the_official_layout(d4rl_mixed: Path) -> None:
    import minari

    with temporary_env("MINARI_DATASETS_PATH", str(d4rl_mixed)):
        dataset = minari.load_dataset(D4RL_ID)
    spec = dataset.env_spec
    assert spec.id == ENV and spec.max_episode_steps == 450
    assert spec.kwargs["remove_task_when_completed"] is False and spec.kwargs["terminate_on_tasks_completed"] is False
    space = dataset.observation_space
    assert set(space["desired_goal"].spaces) == set(DEFAULT_TASKS) and space["observation"].shape == (59,)
    episode = next(dataset.iterate_episodes())
    assert not episode.infos  # none of our per-step skill infos


def test_pretrain_bc_and_skill_replay_run_on_it(d4rl_mixed: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.set_num_threads(1)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(d4rl_mixed))
    config = tmp_path / "tiny.yml"
    config.write_text(
        yaml.safe_dump(
            {
                "data": {"obs_dim": 59, "action_dim": 9},
                "net": {"hidden_size": 16, "latent_dim": 4, "horizon": 5, "decoder_layers": 1, "prior_layers": 1},
                "optim": {"batch_size": 16, "steps_per_epoch": 4},
                "dpm": {"min_birth_atoms": 10, "refit_epochs": [0]},
                "plots": {"enabled": False},
            }
        )
    )
    prior = tmp_path / "prior"
    assert main(["pretrain", "--dataset", D4RL_ID, "--out", str(prior), "--config", str(config), "--epochs", "1",
                 "--no-progress"]) == 0  # fmt: skip
    model = SkillModel.load(prior / "skill_model.pt")
    assert model.metadata["dataset_id"] == D4RL_ID and model.obs_dim == 59

    tiny = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])",
            "bc_epochs:1", "bc_batch_size:16"]  # fmt: skip
    assert main(["train", "--algo", "bc", "--dataset", D4RL_ID, "-n", "40", "-f", str(tmp_path / "logs"), "--seed", "0",
                 "--verbose", "0", "--eval-freq", "0", "--env-kwargs", "max_episode_steps:20", "-params", *tiny]) == 0  # fmt: skip
    from sb3_helios.baselines import BCSAC

    bc = BCSAC.load(tmp_path / "logs" / "bc" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    assert bc.bc_info["n_steps"] == 40 + 33 + 36

    spec = importlib.util.spec_from_file_location(
        "bench_skill_replay", Path(__file__).resolve().parents[1] / "bench" / "skill_replay.py"
    )
    replay = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(replay)
    text = replay.main([str(prior / "skill_model.pt"), "--dataset", D4RL_ID, "--episodes", "2"])
    assert "2 episodes of `D4RL/kitchen/mixed-v2`" in text and "450-step env" in text
