"""The training modules' use of SB3 utilities: the vec env's wrapper order, the linear schedule, run ids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.monitor import Monitor

from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig
from sb3_helios.training.envs import SubtaskInfo, default_env_kwargs, make_vec_env, skill_wrapper
from sb3_helios.training.hyperparams import resolve_hyperparams
from sb3_helios.training.run_folders import latest_run_id, new_run_dir

HORIZON = 3


def _chain(env) -> list[type]:
    kinds = []
    while env is not None:
        kinds.append(type(env))
        env = getattr(env, "env", None)
    return kinds


def test_vec_env_has_one_monitor_inside_the_skill_wrapper(tmp_path: Path) -> None:
    torch.manual_seed(0)
    skills = SkillModel(59, 9, SkillNetConfig(hidden_size=8, latent_dim=2, horizon=HORIZON, decoder_layers=1, prior_layers=1))
    kwargs = default_env_kwargs(env_kwargs={"max_episode_steps": 7})
    vec_env = make_vec_env(kwargs, 2, seed=3, wrap=skill_wrapper(skills), monitor_dir=tmp_path)
    try:
        chain = _chain(vec_env.envs[0])
        assert chain[0] is SkillActionWrapper and chain[1] is Monitor and chain[2] is SubtaskInfo
        assert chain.count(Monitor) == 1
        vec_env.reset()
        for _ in range(3):  # 3 skills of 3 env steps: one 7-step episode (the last skill cut short)
            _, _, dones, infos = vec_env.step(np.zeros((2, 2), dtype=np.float32))
        assert dones.all() and infos[0]["episode"]["l"] == 7  # env steps, not skills
    finally:
        vec_env.close()
    rows = (tmp_path / "0.monitor.csv").read_text().splitlines()
    assert rows[1] == "r,l,t,subtasks" and rows[2].split(",")[1] == "7"
    assert (tmp_path / "1.monitor.csv").is_file()


def test_lin_learning_rate_is_rl_zoos_schedule() -> None:
    rh = resolve_hyperparams({"n_timesteps": 30, "learning_rate": "lin_3e-4"}, horizon=HORIZON)
    schedule = rh.algo_kwargs["learning_rate"]
    for progress in (1.0, 0.75, 0.5, 0.1, 0.0):
        assert schedule(progress) == pytest.approx(progress * 3e-4, rel=1e-12, abs=1e-18)
    assert rh.total_timesteps == 10


def test_run_ids_count_up(tmp_path: Path) -> None:
    assert latest_run_id(tmp_path / "helios", "FrankaKitchen-v1") == 0
    first = new_run_dir(tmp_path, "helios", "FrankaKitchen-v1")
    (tmp_path / "helios" / "FrankaKitchen-v1_x").mkdir()  # not a run id
    (tmp_path / "helios" / "Other-v0_9").mkdir()  # another env
    second = new_run_dir(tmp_path, "helios", "FrankaKitchen-v1")
    assert (first.name, second.name) == ("FrankaKitchen-v1_1", "FrankaKitchen-v1_2")
    assert latest_run_id(tmp_path / "helios", "FrankaKitchen-v1") == 2


def test_plan_run_takes_one_frozen_config(tmp_path: Path) -> None:
    import dataclasses

    from sb3_helios.training.experiment import RunConfig, plan_run

    config = RunConfig("sac", n_timesteps=100, seed=3, log_folder=tmp_path / "logs", hyperparams={"learning_starts": 10},
                       env_kwargs={"max_episode_steps": 20}, verbose=0)  # fmt: skip
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.seed = 4  # type: ignore[misc]
    plan = plan_run(config)
    assert (plan.seed, plan.remaining, plan.horizon, plan.save_path) == (3, 100, 1, None)
    assert plan.hyperparams["learning_starts"] == 10 and plan.env_kwargs["max_episode_steps"] == 20
    assert plan.args_record["algo"] == "sac" and not (tmp_path / "logs").exists()  # planning writes nothing
