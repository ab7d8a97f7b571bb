"""HeliosSAC round trips: the zip alone restores policy, skill model and DPM; learning continues."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import HeliosSAC, SkillReplayBuffer
from sb3_helios.skills.dpm import DirichletProcessMixture

th.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SMALL = dict(batch_size=16, learning_starts=10, policy_kwargs=dict(net_arch=[32, 32]), seed=0)


@pytest.fixture
def dpm_skill_model(make_skill_model):
    """A toy-env skill model with a DPM fitted on two clusters of latents."""
    model = make_skill_model(obs_dim=4, action_dim=2, latent_dim=3)
    rng = np.random.default_rng(0)
    latents = np.r_[rng.normal(-2, 0.5, (300, 3)), rng.normal(2, 0.5, (300, 3))]
    model.dpm = DirichletProcessMixture(random_state=0, min_birth_atoms=50).fit(latents)
    return model


def _toy_env(make_toy_env, skill_model, limit=12):
    return SkillActionWrapper(TimeLimit(make_toy_env(), limit), skill_model, latent_bound=1.5, latent_map="identity")


def test_zip_alone_restores_everything(tmp_path, dpm_skill_model, make_toy_env):
    artifact = dpm_skill_model.save(tmp_path / "skill_model.pt")
    model = HeliosSAC("MlpPolicy", _toy_env(make_toy_env, dpm_skill_model), skill_model=artifact, **SMALL)
    model.learn(30)
    model.save(tmp_path / "agent.zip")
    artifact.unlink()  # nothing but the zip is needed from here on

    loaded = HeliosSAC.load(tmp_path / "agent.zip")
    obs = np.random.default_rng(1).normal(size=(64, 4)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    saved = model.policy.state_dict()
    for key, value in loaded.policy.state_dict().items():
        assert th.equal(value, saved[key]), key
    for key, value in loaded.skill_model.state_dict().items():
        assert th.equal(value, dpm_skill_model.state_dict()[key]), key
    assert loaded.skill_model.dpm.n_components_ == dpm_skill_model.dpm.n_components_ == 2
    latents = np.random.default_rng(2).normal(size=(20, 3)) * 2
    np.testing.assert_array_equal(loaded.skill_model.dpm.predict(latents), dpm_skill_model.dpm.predict(latents))
    assert (loaded.target_divergence, loaded.kl_estimator, loaded.num_env_steps) == (5.0, "mc", 90)
    assert th.exp(loaded.log_ent_coef).item() == pytest.approx(th.exp(model.log_ent_coef).item())

    # wrap_env rebuilds the same skill wrapper (bound, latent map) without the artifact
    env_a, env_b = loaded.wrap_env(make_toy_env()), _toy_env(make_toy_env, dpm_skill_model)
    assert (env_a.latent_bound, env_a.latent_map) == (1.5, "identity")
    env_a.reset(seed=4)
    env_b.reset(seed=4)
    action = np.array([0.4, -1.1, 1.3], np.float32)
    np.testing.assert_array_equal(env_a.step(action)[-1]["decoded_actions"], env_b.step(action)[-1]["decoded_actions"])


def test_learning_continues_after_load(tmp_path, toy_skill_model, make_toy_env):
    model = HeliosSAC("MlpPolicy", _toy_env(make_toy_env, toy_skill_model), skill_model=toy_skill_model, **SMALL)
    model.learn(20)
    model.save(tmp_path / "agent.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = HeliosSAC.load(tmp_path / "agent.zip")
    loaded.set_env(loaded.wrap_env(TimeLimit(make_toy_env(), 12)))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(loaded.replay_buffer, SkillReplayBuffer)
    np.testing.assert_array_equal(loaded.replay_buffer.skill_steps, model.replay_buffer.skill_steps)
    before = {k: v.clone() for k, v in loaded.policy.state_dict().items()}
    loaded.learn(15, reset_num_timesteps=False)
    assert loaded.num_timesteps == 35 and loaded._n_updates == model._n_updates + 15
    assert loaded.num_env_steps == 105  # 35 skills of 3 env steps, counted across the reload
    changed = [k for k, v in loaded.policy.state_dict().items() if not th.equal(v, before[k])]
    assert any(k.startswith("actor.") for k in changed) and any(k.startswith("critic.") for k in changed)
    assert not any(k.startswith("skill_model.") for k in changed)


def test_load_with_env_and_evaluate_kitchen(tmp_path, tiny_skill_model):
    env = SkillActionWrapper(make_kitchen_env(max_episode_steps=18), tiny_skill_model)
    model = HeliosSAC("MlpPolicy", env, skill_model=tiny_skill_model, **SMALL)
    model.learn(15)
    model.save(tmp_path / "kitchen.zip")
    # Monitor inside the skill wrapper, as the zoo's env wrappers place it
    eval_env = model.wrap_env(Monitor(make_kitchen_env(max_episode_steps=18)))
    loaded = HeliosSAC.load(tmp_path / "kitchen.zip", env=eval_env)
    rewards, lengths = evaluate_policy(loaded, loaded.get_env(), n_eval_episodes=2, return_episode_rewards=True)
    assert lengths == [18, 18] and all(np.isfinite(rewards))
    obs = loaded.get_env().reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_position_only_prior_travels_with_the_zip(tmp_path):
    from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

    th.manual_seed(0)
    cfg = SkillNetConfig(
        hidden_size=16,
        latent_dim=4,
        horizon=3,
        decoder_layers=1,
        prior_layers=1,
        obs_features=tuple(range(9)) + tuple(range(18, 39)),
    )
    skill_model = SkillModel(59, 9, cfg).eval()
    env = SkillActionWrapper(make_kitchen_env(max_episode_steps=12), skill_model)
    model = HeliosSAC("MlpPolicy", env, skill_model=skill_model, **SMALL)
    obs = th.randn(5, 59)
    moved = obs.clone()
    moved[:, 9:18] += 2.0
    with th.no_grad():  # the actor is a copy of the prior: it sees positions only too
        th.testing.assert_close(model.actor(obs, deterministic=True), model.actor(moved, deterministic=True), rtol=0, atol=0)
    model.learn(9)
    model.save(tmp_path / "m.zip")
    loaded = HeliosSAC.load(tmp_path / "m.zip")
    assert loaded.policy.skill_model.net_config.obs_features == cfg.obs_features
    np.testing.assert_array_equal(
        loaded.predict(obs.numpy(), deterministic=True)[0], model.predict(obs.numpy(), deterministic=True)[0]
    )
