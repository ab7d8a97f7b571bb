"""The domain registry: the kitchen and PointMaze entries, a toy domain added as one entry, and the generic path.

The generic path is the one a user with their own Gymnasium env and Minari dataset takes:
``pretrain --dataset <their data>`` (dims from the data), ``train --env <their id>``, ``evaluate``.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import _stack, write_minari_dataset

from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.domains import (
    DOMAINS,
    SUCCESS_TASK,
    DomainSpec,
    dataset_domain,
    default_domain,
    get_domain,
    register_domain,
    unregister_domain,
)
from sb3_helios.evaluate import skill_model_env_id
from sb3_helios.skills.skill_model import SkillModel

TINY_PRETRAIN = {
    "net": {"hidden_size": 16, "latent_dim": 2, "horizon": 4, "decoder_layers": 2, "prior_layers": 2},
    "optim": {"batch_size": 16, "steps_per_epoch": 5, "epochs": 1},
    "dpm": {"enabled": False},
    "plots": {"enabled": False},
}


# --------------------------------------------------------------------------- the registered domains
def test_the_registered_domains_and_their_envs() -> None:
    kitchen, maze = get_domain("FrankaKitchen-v1"), get_domain("PointMaze_Large-v3")
    assert default_domain() is kitchen and {"kitchen", "pointmaze"} <= set(DOMAINS)
    assert kitchen.env_kwargs()["max_episode_steps"] == 280 and len(kitchen.task_names()) == 4
    assert kitchen.task_names({"tasks": ["kettle"]}) == ("kettle",)
    assert kitchen.dims() == (59, 9) and maze.dims() == (4, 2)
    assert maze.task_names() == (SUCCESS_TASK,) and maze.env_kwargs() == {"max_episode_steps": 800}
    for domain in (kitchen, maze):
        assert domain.dataset_id and domain.collector and domain.zoo_env_id
        assert set(domain.prior_configs) == {"helios", "spirl", "flat_prior"}
    assert dataset_domain("helios/kitchen-scripted-v1") is kitchen and dataset_domain("helios/pointmaze-large-v0") is maze
    # The paper's zero-shot claim: the kitchen's four tasks and three more; PointMaze has no such claim.
    assert kitchen.zero_shot_tasks[:4] == kitchen.task_names() and len(kitchen.zero_shot_tasks) == 7
    assert maze.zero_shot_tasks == ()


def test_each_domain_checks_its_own_kwargs() -> None:
    with pytest.raises(HeliosError, match=r"unknown --env-kwargs key\(s\) \['goal'\]"):
        get_domain("FrankaKitchen-v1").env_kwargs({"goal": 1})
    with pytest.raises(HeliosError, match="unknown kitchen task"):
        get_domain("FrankaKitchen-v1").env_kwargs(tasks=["kettle", "dishes"])
    with pytest.raises(HeliosError, match="reward_type must be 'sparse' or 'dense'"):
        get_domain("PointMaze_Large-v3").env_kwargs({"reward_type": "shaped"})
    with pytest.raises(HeliosError, match="--tasks is for envs with a task list"):
        get_domain("PointMaze_Large-v3").env_kwargs(tasks=["kettle"])
    with pytest.raises(HeliosError, match="unknown env id 'NoSuchEnv-v0'"):
        get_domain("NoSuchEnv-v0")


def test_success_counts_as_the_one_task_of_a_goal_env() -> None:
    maze = get_domain("PointMaze_Large-v3")
    # A goal one cell from the start: the scripted controller's first steps reach it.
    env = maze.make_scored_env(max_episode_steps=50, maze_map=_corridor_map())
    try:
        obs, _ = env.reset(seed=0)
        goal = env.unwrapped.goal
        done, info = False, {}
        while not done:
            action = np.clip(10.0 * (goal - obs[:2]) - obs[2:], -1, 1)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        assert terminated and info["tasks_completed"] == [SUCCESS_TASK] and info["subtasks"] == 1
    finally:
        env.close()


def _corridor_map() -> list[list[int | str]]:
    return [[1, 1, 1, 1], [1, "r", "g", 1], [1, 1, 1, 1]]


# --------------------------------------------------------------------------- a toy domain as one entry
class ToyReach(gym.Env):
    """A 2-D point that moves by its action; success within 0.2 of (1, 1)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.1, 0.1, 2).astype(np.float32)
        return self.pos.copy(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.3 * np.asarray(action, dtype=np.float32), -2, 2).astype(np.float32)
        success = bool(np.linalg.norm(self.pos - 1.0) < 0.2)
        return self.pos.copy(), float(success), success, False, {"is_success": success}


def make_toy_env(max_episode_steps: int = 20, render_mode: str | None = None, **kwargs) -> gym.Env:
    return gym.wrappers.TimeLimit(ToyReach(), max_episode_steps)


@pytest.fixture
def toy_domain():
    spec = register_domain(
        DomainSpec(
            name="toy",
            env_id="HeliosToyReach-v0",
            factory=make_toy_env,
            default_env_kwargs={"max_episode_steps": 20},
            label="toy reach",
        )  # fmt: skip
    )
    yield spec
    unregister_domain("toy")


def test_a_domain_added_as_one_entry_trains_and_evaluates(toy_domain, tmp_path: Path, capsys) -> None:
    conf = tmp_path / "sac.yml"
    conf.write_text(yaml.safe_dump({"HeliosToyReach-v0": {"n_timesteps": 120, "learning_starts": 40, "batch_size": 16,
                                                           "buffer_size": 1000, "policy_kwargs": "dict(net_arch=[16])"}}))  # fmt: skip
    args = ["train", "--algo", "sac", "--env", "HeliosToyReach-v0", "-conf", str(conf), "-f", str(tmp_path / "logs"),
            "--eval-freq", "60", "--eval-episodes", "2", "--seed", "0", "--num-threads", "1"]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    run = tmp_path / "logs" / "sac" / "HeliosToyReach-v0_1"
    assert (run / "HeliosToyReach-v0.zip").is_file()
    assert yaml.safe_load((run / "HeliosToyReach-v0" / "args.yml").read_text())["env"] == "HeliosToyReach-v0"
    with np.load(run / "evaluations.npz") as npz:
        assert npz["subtasks"].shape == (2, 2) and set(npz["subtasks"].ravel()) <= {0, 1}
    report = tmp_path / "eval.json"
    assert main(["evaluate", str(run / "HeliosToyReach-v0.zip"), "--episodes", "3", "--json", str(report), "--no-plot"]) == 0
    data = json.loads(report.read_text())
    assert data["tasks"] == [SUCCESS_TASK] and len(data["episodes"]) == 3
    # The registry is read when a command runs: once removed, the id is unknown again.
    unregister_domain("toy")
    capsys.readouterr()
    assert main(args[:-4] + ["--seed", "1"]) == 2
    assert "unknown env id 'HeliosToyReach-v0'" in capsys.readouterr().err


def test_a_domain_names_its_observation_subsets_for_the_skill_networks() -> None:
    from sb3_helios.skills.pretrain import load_config

    with pytest.raises(HeliosError, match="unknown net.obs_features 'toy_position'"):
        load_config({"net": {"obs_features": "toy_position"}})
    register_domain(DomainSpec(name="toy", env_id="HeliosToyReach-v0", factory=make_toy_env,
                               obs_feature_sets={"toy_position": (0,)}))  # fmt: skip
    try:
        assert load_config({"net": {"obs_features": "toy_position"}}).net.obs_features == (0,)
        assert load_config("kitchen").net.obs_features == tuple(range(9)) + tuple(range(18, 39))
        with pytest.raises(HeliosError, match=r"obs feature set\(s\) \['toy_position'\] already belong to domain 'toy'"):
            register_domain(DomainSpec(name="toy2", env_id="HeliosToyReach-v1", factory=make_toy_env,
                                       obs_feature_sets={"toy_position": (1,)}))  # fmt: skip
    finally:
        unregister_domain("toy")
        unregister_domain("toy2")


# --------------------------------------------------------------------------- any Gymnasium env + Minari dataset
@pytest.fixture
def umaze_dataset(tmp_path: Path) -> Path:
    """6 random-action episodes of PointMaze_UMaze-v3 (a goal env no domain registers), written as a Minari dataset."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make("PointMaze_UMaze-v3", max_episode_steps=40)
    rng = np.random.default_rng(0)
    episodes = []
    for episode in range(6):
        obs, _ = env.reset(seed=episode)
        observations, actions, action, done = [copy.deepcopy(obs)], [], np.zeros(2), False
        while not done:
            action = np.clip(0.7 * action + 0.5 * rng.uniform(-1, 1, 2), -1, 1)
            obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            observations.append(copy.deepcopy(obs))
            actions.append(action.copy())
            done = terminated or truncated
        episodes.append((_stack(observations), np.asarray(actions)))
    fixture = write_minari_dataset(tmp_path / "minari", "tests/umaze-random-v0", episodes, env=env)
    env.close()
    return fixture.path


def test_any_env_and_its_minari_dataset_pretrain_train_and_evaluate(umaze_dataset: Path, tmp_path: Path, capsys) -> None:
    config = tmp_path / "tiny.yml"
    config.write_text(yaml.safe_dump(TINY_PRETRAIN))
    prior = tmp_path / "prior"
    # The dims come from the data (4-D state, 2-D actions): no domain config names them.
    assert main(["pretrain", "--dataset", str(umaze_dataset), "--out", str(prior), "--config", str(config),
                 "--no-progress", "--threads", "1"]) == 0, capsys.readouterr().err  # fmt: skip
    model = SkillModel.load(prior / "skill_model.pt")
    assert (model.obs_dim, model.action_dim, model.horizon) == (4, 2, 4)
    # The prior knows its data's env (its gallery is decoded there), though no domain and no dataset id names it.
    assert model.metadata["env_id"] == "PointMaze_UMaze-v3" and skill_model_env_id(model) == "PointMaze_UMaze-v3"
    capsys.readouterr()
    logs = tmp_path / "logs"
    assert main(["train", "--algo", "helios", "--env", "PointMaze_UMaze-v3", "--prior", str(prior / "skill_model.pt"),
                 "-n", "200", "-params", "learning_starts:80", "batch_size:8", "buffer_size:500",
                 "--env-kwargs", "max_episode_steps:40", "--eval-freq", "100", "--eval-episodes", "1",
                 "-f", str(logs), "--seed", "0", "--num-threads", "1"]) == 0, capsys.readouterr().err  # fmt: skip
    # The packaged helios.yml has no entry for this env: the default domain's settings, said once.
    assert "has no PointMaze_UMaze-v3 entry; using its FrankaKitchen-v1 hyperparameters" in capsys.readouterr().err
    zip_path = logs / "helios" / "PointMaze_UMaze-v3_1" / "PointMaze_UMaze-v3.zip"
    report = tmp_path / "eval.json"
    assert main(["evaluate", str(zip_path), "--episodes", "2", "--json", str(report), "--no-plot"]) == 0
    data = json.loads(report.read_text())
    assert data["tasks"] == [SUCCESS_TASK] and {len(e["tasks_completed"]) for e in data["episodes"]} <= {0, 1}
    assert all(e["env_steps"] <= 40 for e in data["episodes"])  # the run's own episode length, from its args.yml


def test_a_priors_env_comes_from_its_metadata_else_its_datasets_domain() -> None:
    """Priors saved before ``env_id`` was recorded: their dataset id, or the first of several that a domain owns."""
    from conftest import make_tiny_skill_model

    model = make_tiny_skill_model(obs_dim=4, action_dim=2, latent_dim=3, horizon=3)
    for metadata, env_id in (
        ({"dataset_id": "/data/my_maze_run"}, None),
        ({"dataset_id": "helios/pointmaze-large-v0"}, "PointMaze_Large-v3"),
        ({"dataset_id": "/data/a + helios/pointmaze-large-v0", "datasets": ["/data/a", "helios/pointmaze-large-v0"]},
         "PointMaze_Large-v3"),
        ({"dataset_id": "helios/kitchen-mixed-v0", "env_id": "PointMaze_UMaze-v3"}, "PointMaze_UMaze-v3"),
    ):  # fmt: skip
        model.metadata = metadata
        assert skill_model_env_id(model) == env_id, metadata


def test_an_env_whose_dict_observation_has_no_state_entry_is_refused_in_one_line() -> None:
    gym.register("HeliosTestDictObs-v0", entry_point=_DictObsEnv)
    try:
        with pytest.raises(HeliosError, match="dict observations without an 'observation' entry"):
            get_domain("HeliosTestDictObs-v0").dims()
    finally:
        gym.registry.pop("HeliosTestDictObs-v0")


class _DictObsEnv(gym.Env):
    observation_space = gym.spaces.Dict({"pos": gym.spaces.Box(-1, 1, (2,))})
    action_space = gym.spaces.Box(-1, 1, (2,))


def test_the_zoo_plugin_registers_a_skill_env_per_domain(tmp_path: Path) -> None:
    from conftest import make_tiny_skill_model

    import sb3_helios.zoo as plugin

    assert plugin.skill_env_ids() == {
        "HeliosKitchenSkill-v0": "FrankaKitchen-v1",
        "HeliosPointMazeSkill-v0": "PointMaze_Large-v3",
    }
    prior = tmp_path / "maze_skills.pt"
    make_tiny_skill_model(obs_dim=4, action_dim=2, horizon=3).save(prior)
    env = gym.make("HeliosPointMazeSkill-v0", prior=str(prior), episode_steps=7)
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (4,) and env.action_space.shape == (4,)  # the latent skill
        steps = [env.step(env.action_space.sample())[-1]["skill_steps"] for _ in range(3)]
        assert steps[:2] == [3, 3] and sum(steps) == 7  # the 7-step episode ends mid-skill
    finally:
        env.close()
