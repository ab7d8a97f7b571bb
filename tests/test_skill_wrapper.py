"""SkillActionWrapper: env checkers, equality with a hand-stepped decoder, early stops, refusals."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.wrappers import RescaleAction, TimeLimit
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.envs.skill_wrapper import SkillActionWrapper, action_to_latent, latent_to_action

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

ACTION = np.array([0.5, -1.2, 1.9], dtype=np.float32)


def _both_checkers(env: gym.Env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)


@pytest.mark.parametrize("flat", [True, False])
def test_check_env_kitchen(tiny_skill_model, flat, monkeypatch):
    env = SkillActionWrapper(make_kitchen_env(max_episode_steps=30, flat_observation=flat), tiny_skill_model)
    # SB3's checker calls any env whose *unwrapped* base has compute_reward a GoalEnv and then
    # demands a Dict observation; FrankaKitchen-v1 is one, so even KitchenObservation fails that
    # test. The agent sees the flat view, so the check is run on what the wrapper exposes.
    import stable_baselines3.common.env_checker as sb3_checker

    monkeypatch.setattr(sb3_checker, "_is_goal_env", lambda e: hasattr(e, "compute_reward") and e is e.unwrapped)
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (59,), np.float32)
    assert env.action_space == gym.spaces.Box(-2.0, 2.0, (4,), np.float32)
    _both_checkers(env)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (59,)
    assert info["tasks_completed"] == [] and info["skill_steps"] == 0
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["skill_steps"] == 3 and info["tasks_completed"] == []
    assert "tasks_to_complete" in info  # the kitchen's own keys pass through


def test_check_env_toy(toy_skill_model, make_toy_env):
    env = SkillActionWrapper(TimeLimit(make_toy_env(), 20), toy_skill_model, latent_bound=1.5)
    assert env.action_space == gym.spaces.Box(-1.5, 1.5, (3,), np.float32)
    _both_checkers(env)


def test_pendulum_needs_rescaled_actions_then_passes_checkers(make_skill_model):
    skill_model = make_skill_model(obs_dim=3, action_dim=1, latent_dim=2)
    with pytest.raises(HeliosError, match="RescaleAction"):  # Pendulum's torque box is [-2, 2]
        SkillActionWrapper(gym.make("Pendulum-v1"), skill_model)
    env = SkillActionWrapper(RescaleAction(gym.make("Pendulum-v1"), -1.0, 1.0), skill_model)
    _both_checkers(env)


def _hand_rollout(env: gym.Env, skill_model, obs: np.ndarray, z: np.ndarray, max_steps: int):
    total, actions = 0.0, []
    for _ in range(max_steps):
        action = skill_model.act(obs, z).astype(env.action_space.dtype)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        actions.append(action)
        if terminated or truncated:
            break
    return obs, total, terminated, truncated, np.stack(actions)


@pytest.mark.parametrize("latent_map", ["atanh", "identity"])
def test_step_equals_hand_rollout_toy(toy_skill_model, make_toy_env, latent_map):
    env = SkillActionWrapper(make_toy_env(), toy_skill_model, latent_map=latent_map)
    ref = make_toy_env()
    obs, _ = env.reset(seed=3)
    ref_obs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(obs, ref_obs)
    z = np.arctanh(ACTION.astype(np.float64) / 2.0) if latent_map == "atanh" else ACTION
    for _ in range(3):  # several skills: the wrapper keeps decoding on the current observation
        ref_obs, ref_reward, _, _, ref_actions = _hand_rollout(ref, toy_skill_model, ref_obs, z, 3)
        obs, reward, terminated, truncated, info = env.step(ACTION)
        assert info["skill_steps"] == 3 and not terminated and not truncated
        assert reward == pytest.approx(ref_reward, abs=1e-12)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(info["decoded_actions"], ref_actions)
        assert info["t"] == ref._t  # last inner info passed through


def test_step_equals_hand_rollout_kitchen(tiny_skill_model):
    env = SkillActionWrapper(make_kitchen_env(max_episode_steps=30), tiny_skill_model)
    ref = make_kitchen_env(max_episode_steps=30)
    obs, _ = env.reset(seed=5)
    ref_obs, _ = ref.reset(seed=5)
    action = np.array([1.0, -0.3, 0.0, 1.7], dtype=np.float32)
    z = np.arctanh(action.astype(np.float64) / 2.0)
    ref_obs, ref_reward, *_ = _hand_rollout(ref, tiny_skill_model, ref_obs, z, 3)
    obs, reward, _, _, info = env.step(action)
    assert info["skill_steps"] == 3
    np.testing.assert_array_equal(obs, ref_obs)
    assert reward == ref_reward


def test_stops_early_on_truncation(toy_skill_model, make_toy_env):
    env = SkillActionWrapper(TimeLimit(make_toy_env(), max_episode_steps=2), toy_skill_model)
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(ACTION)
    assert info["skill_steps"] == 2 and truncated and not terminated
    assert info["decoded_actions"].shape == (2, 2)


def test_stops_early_on_termination(toy_skill_model, make_toy_env):
    env = SkillActionWrapper(make_toy_env(terminate_at=4), toy_skill_model)
    ref = make_toy_env(terminate_at=4)
    env.reset(seed=1)
    ref_obs, _ = ref.reset(seed=1)
    z = np.arctanh(ACTION.astype(np.float64) / 2.0)
    *_, info = env.step(ACTION)
    assert info["skill_steps"] == 3
    ref_obs, *_ = _hand_rollout(ref, toy_skill_model, ref_obs, z, 3)
    ref_obs, ref_reward, *_ = _hand_rollout(ref, toy_skill_model, ref_obs, z, 3)
    obs, reward, terminated, truncated, info = env.step(ACTION)
    assert info["skill_steps"] == 1 and terminated and not truncated
    assert reward == pytest.approx(ref_reward, abs=1e-12)
    np.testing.assert_array_equal(obs, ref_obs)


def test_tasks_completed_accumulate_and_reset(toy_skill_model, make_toy_env):
    env = SkillActionWrapper(make_toy_env(task_steps={2: "kettle", 5: "microwave"}), toy_skill_model)
    env.reset(seed=0)
    assert env.step(ACTION)[-1]["tasks_completed"] == ["kettle"]
    assert env.step(ACTION)[-1]["tasks_completed"] == ["kettle", "microwave"]
    assert env.step(ACTION)[-1]["tasks_completed"] == ["kettle", "microwave"]
    _, info = env.reset(seed=0)
    assert info["tasks_completed"] == []
    assert env.step(ACTION)[-1]["tasks_completed"] == ["kettle"]


class _SucceedsAt(gym.Wrapper):
    """``info['success']`` from env step ``at`` on, as a Gymnasium-Robotics goal env reports it."""

    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self._t = at, 0

    def reset(self, **kwargs):
        self._t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        return obs, reward, terminated, truncated, {**info, "success": self._t >= self.at}


def test_the_success_of_a_goal_env_is_its_task_through_the_skill_wrapper(toy_skill_model, make_toy_env):
    """A domain without a task list (PointMaze, any goal env): SuccessInfo's ``['success']`` survives the wrapper."""
    from sb3_helios.envs.observation import SuccessInfo

    env = SkillActionWrapper(SuccessInfo(_SucceedsAt(make_toy_env(), at=toy_skill_model.horizon + 1)), toy_skill_model)
    env.reset(seed=0)
    assert env.step(ACTION)[-1]["tasks_completed"] == []
    assert env.step(ACTION)[-1]["tasks_completed"] == ["success"]
    assert env.reset(seed=0)[1]["tasks_completed"] == []


def test_decoded_actions_can_be_left_out(toy_skill_model, make_toy_env):
    env = SkillActionWrapper(make_toy_env(), toy_skill_model, return_actions=False)
    env.reset(seed=0)
    assert "decoded_actions" not in env.step(ACTION)[-1]


class _ZeroSkills:
    """A predictor for evaluate_policy that always picks the skill z = 0."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 3), np.float32), None


def test_monitor_inside_reaches_evaluate_policy(toy_skill_model, make_toy_env):
    # Monitor wraps inside (as zoo env_wrappers do): its "episode" info must pass through.
    venv = DummyVecEnv([lambda: SkillActionWrapper(Monitor(TimeLimit(make_toy_env(), 7)), toy_skill_model)])
    rewards, lengths = evaluate_policy(_ZeroSkills(), venv, n_eval_episodes=2, return_episode_rewards=True)
    assert lengths == [7, 7]  # Monitor counts env steps: 3 skills of 3 + 3 + 1 steps
    env = SkillActionWrapper(Monitor(TimeLimit(make_toy_env(), 7)), toy_skill_model)
    env.reset(seed=0)
    total, done, info = 0.0, False, {}
    while not done:
        _, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        total += reward
        done = terminated or truncated
    assert info["episode"]["l"] == 7 and info["episode"]["r"] == pytest.approx(total, abs=1e-5)


def test_skill_model_from_path(tmp_path, toy_skill_model, make_toy_env):
    path = toy_skill_model.save(tmp_path / "skill_model.pt")
    by_path = SkillActionWrapper(make_toy_env(), path)
    by_object = SkillActionWrapper(make_toy_env(), toy_skill_model)
    by_path.reset(seed=2)
    by_object.reset(seed=2)
    np.testing.assert_array_equal(by_path.step(ACTION)[0], by_object.step(ACTION)[0])


def test_unsquashed_decoder_is_clipped_to_the_env_box(make_skill_model, make_toy_env):
    skill_model = make_skill_model(obs_dim=4, action_dim=2, latent_dim=3, squash_actions=False)
    with torch.no_grad():  # make the raw decoder output large
        skill_model.decoder.net[-1].bias.fill_(10.0)
    env = SkillActionWrapper(make_toy_env(action_bound=2.0), skill_model)
    env.reset(seed=0)
    actions = env.step(ACTION)[-1]["decoded_actions"]
    assert np.all(actions == 2.0)


@pytest.mark.parametrize(
    "env_kwargs, wrapper_kwargs, match",
    [
        (dict(obs_dim=5), {}, "observation has shape"),
        (dict(action_dim=3), {}, "actions of shape"),
        (dict(action_bound=2.0), {}, r"squashes its actions to \[-1, 1\]"),
        ({}, dict(latent_bound=0.0), "latent_bound"),
        ({}, dict(latent_map="sigmoid"), "latent_map"),
    ],
)
def test_refuses_mismatches(toy_skill_model, make_toy_env, env_kwargs, wrapper_kwargs, match):
    with pytest.raises(HeliosError, match=match):
        SkillActionWrapper(make_toy_env(**env_kwargs), toy_skill_model, **wrapper_kwargs)


def test_refuses_discrete_actions_and_bad_dict_key(toy_skill_model, tiny_skill_model):
    env = make_kitchen_env(max_episode_steps=10, flat_observation=False)
    with pytest.raises(HeliosError, match="no key 'state'"):
        SkillActionWrapper(env, tiny_skill_model, obs_key="state")
    with pytest.raises(HeliosError, match="continuous actions"):
        SkillActionWrapper(gym.make("CartPole-v1"), toy_skill_model)
    with pytest.raises(HeliosError, match="does not exist"):
        SkillActionWrapper(gym.make("CartPole-v1"), "/nonexistent/skill_model.pt")


def test_latent_maps_round_trip():
    z = np.array([-3.0, -0.5, 0.0, 0.7, 2.5])
    np.testing.assert_allclose(action_to_latent(latent_to_action(z, 2.0), 2.0), z, atol=1e-5)
    np.testing.assert_allclose(
        action_to_latent(latent_to_action(z, 2.0, "identity"), 2.0, "identity"), np.clip(z, -2, 2), atol=1e-6
    )
    # a saturated action (|a| == b, as float32 tanh gives) stays finite
    assert np.all(np.isfinite(action_to_latent(np.array([2.0, -2.0]), 2.0)))
