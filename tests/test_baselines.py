"""Flat-action baselines: the single-step prior (fit, artifact, FlatPriorSAC) and BC + SAC fine-tuning."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from torch.distributions import Independent, Normal, kl_divergence

from sb3_helios.baselines import (
    BCSAC,
    FlatActionPrior,
    FlatPriorSAC,
    bc_pretrain_actor,
    fit_flat_prior,
    make_bc_model,
    make_flat_prior_model,
    pretrain_flat_prior,
)
from sb3_helios.baselines.flat_action_prior import evaluate_nll
from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import HeliosSAC, PriorRegularizedSAC

th.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SMALL = dict(batch_size=16, learning_starts=10, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
TINY_PRETRAIN = {
    "data": {"obs_dim": None, "action_dim": None},
    "net": {"hidden_size": 16, "prior_layers": 2},
    "optim": {"epochs": 3, "batch_size": 64},
}


def _tiny_prior(obs_dim: int = 4, action_dim: int = 2, seed: int = 0) -> FlatActionPrior:
    """A small prior with non-trivial normalisation and BatchNorm statistics."""
    th.manual_seed(seed)
    prior = FlatActionPrior(obs_dim, action_dim, hidden_size=16, n_hidden=2)
    gen = th.Generator().manual_seed(seed)
    prior.set_obs_normalization(th.rand(obs_dim, generator=gen) * 0.1, 0.5 + th.rand(obs_dim, generator=gen))
    prior.train()
    with th.no_grad():
        for _ in range(5):
            prior(th.randn(64, obs_dim, generator=gen))
    return prior.eval()


def _toy(make_toy_env, limit: int = 12, **kwargs):
    return TimeLimit(make_toy_env(**kwargs), limit)


# ---------------------------------------------------------------------------- the prior
def test_fit_recovers_a_known_action_distribution():
    rng = np.random.default_rng(0)
    weights, bias, sigma = np.array([[0.8, -0.4, 0.0], [0.3, 0.5, -0.6]]), np.array([0.5, -0.3]), np.array([0.3, 0.6])

    def data(n):
        obs = rng.normal(size=(n, 3)).astype(np.float32)
        u = obs @ weights.T + bias + sigma * rng.normal(size=(n, 2))
        return obs, np.tanh(u).astype(np.float32)

    (obs, act), (val_obs, val_act) = data(4000), data(1000)
    th.manual_seed(0)
    prior = FlatActionPrior(3, 2, hidden_size=32, n_hidden=2)
    untrained = evaluate_nll(prior, val_obs, val_act)
    history = fit_flat_prior(
        prior, obs, act, epochs=25, batch_size=128, lr=3e-3, seed=0, val_observations=val_obs, val_actions=val_act
    )
    assert history[-1]["nll"] < history[0]["nll"] - 0.3 and history[-1]["val_nll"] < untrained - 1.0
    # The best achievable NLL is the entropy of the true Gaussians: sum(log sigma + 0.5 log(2 pi e)).
    assert history[-1]["val_nll"] == pytest.approx(np.sum(np.log(sigma) + 0.5 * np.log(2 * np.pi * np.e)), abs=0.1)
    with th.no_grad():
        mean, log_std = prior(th.as_tensor(val_obs))
    true_mean = val_obs @ weights.T + bias
    assert np.sqrt(np.mean((mean.numpy() - true_mean) ** 2)) < 0.1
    np.testing.assert_allclose(log_std.exp().mean(0).numpy(), sigma, rtol=0.15)
    assert not prior.training


def test_pretrain_writes_a_validated_artifact(synthetic_dataset, tmp_path):
    out = tmp_path / "flat_prior.pt"
    prior = pretrain_flat_prior(synthetic_dataset.path, out, overrides=TINY_PRETRAIN, seed=0)
    loaded = FlatActionPrior.load(out)
    obs = th.randn(16, 6)
    for a, b in zip(prior(obs), loaded(obs)):
        th.testing.assert_close(a, b)
    meta = loaded.metadata
    assert meta["dataset_id"] == "tests/synthetic-v0" and len(meta["metrics"]) == 3
    assert meta["metrics"][-1]["nll"] < meta["metrics"][0]["nll"] and np.isfinite(meta["metrics"][-1]["val_nll"])
    assert meta["n_steps"] == 12 * 60 and len(meta["val_episodes"]) == 1
    assert not th.allclose(loaded.net.obs_norm.std, th.ones(6))  # normalised with the data's statistics

    with pytest.raises(HeliosError, match="already exists; pass force=True"):
        pretrain_flat_prior(synthetic_dataset.path, out, overrides=TINY_PRETRAIN)
    pretrain_flat_prior(synthetic_dataset.path, tmp_path, overrides=TINY_PRETRAIN, epochs=1, force=True)
    assert len(FlatActionPrior.load(out).metadata["metrics"]) == 1  # a directory gets flat_prior.pt inside


def test_the_default_config_is_the_datas_domains(synthetic_dataset, tmp_path):
    """The flat prior's packaged config of the data's domain (``DomainSpec.prior_configs``), else the generic defaults."""
    from sb3_helios.baselines.flat_action_prior import default_flat_config

    assert default_flat_config("helios/kitchen-scripted-v2") == "flat_prior"
    assert default_flat_config("helios/pointmaze-large-v0") == "pointmaze_flat_prior"
    assert default_flat_config(synthetic_dataset.path) is None  # data of no registered domain
    # The generic defaults take the dims from the data (the kitchen's config would refuse these 6-D observations).
    tiny = {k: TINY_PRETRAIN[k] for k in ("net", "optim")}
    prior = pretrain_flat_prior(synthetic_dataset.path, tmp_path / "p.pt", overrides=tiny)
    assert prior.obs_dim == 6 and prior.metadata["config"]["data"]["obs_dim"] is None


def test_loader_refuses_foreign_and_damaged_files(tmp_path, tiny_skill_model):
    good = _tiny_prior().save(tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    (tmp_path / "text.pt").write_text("not a model")
    tiny_skill_model.save(tmp_path / "skill.pt")
    payload = th.load(good, weights_only=False)
    th.save({**payload, "format_version": 99}, tmp_path / "future.pt")
    th.save({**payload, "state_dict": {}}, tmp_path / "empty.pt")
    for name, match in [
        ("missing.pt", "does not exist"),
        ("truncated.pt", "flat prior .* is damaged \\(BadZipFile"),
        ("text.pt", "not a readable flat prior"),
        ("skill.pt", "it is a skill model"),
        ("future.pt", "format version 99"),
        ("empty.pt", "damaged flat prior"),
    ]:
        with pytest.raises(HeliosError, match=match):
            FlatActionPrior.load(tmp_path / name)


def test_pretrain_refuses_bad_data(synthetic_dataset, make_minari_dataset, tmp_path):
    with pytest.raises(HeliosError, match="data.obs_dim=59"):  # the kitchen's packaged config expects kitchen data
        pretrain_flat_prior(synthetic_dataset.path, tmp_path / "p.pt", config="flat_prior")
    rng = np.random.default_rng(0)
    wide = gym.spaces.Box(-3.0, 3.0, (2,), np.float32)  # actions of 2 inside their space: loud, not damaged
    loud = make_minari_dataset("tests/loud-v0", [(rng.normal(size=(11, 3)), 2 * np.ones((10, 2))) for _ in range(2)],
                               action_space=wide)  # fmt: skip
    with pytest.raises(HeliosError, match="reach 2 in magnitude"):
        pretrain_flat_prior(loud.path, tmp_path / "p.pt", overrides=TINY_PRETRAIN)
    assert not (tmp_path / "p.pt").exists()
    with pytest.raises(HeliosError, match="expected \\(N, 3\\)"):
        fit_flat_prior(FlatActionPrior(3, 2), np.zeros((5, 4)), np.zeros((5, 2)))


# ---------------------------------------------------------------------------- FlatPriorSAC
def test_actor_starts_as_the_prior_and_the_divergence_is_the_kl(make_toy_env):
    prior = _tiny_prior()
    # the closed form, to compare exactly (the default MC estimate is tested against it in test_helios_sac)
    model = FlatPriorSAC("MlpPolicy", _toy(make_toy_env), prior=prior, kl_estimator="analytic", **SMALL)
    obs = th.randn(32, 4)
    model.policy.set_training_mode(True)  # the BatchNorm of the copy stays in eval mode anyway
    mean, log_std, _ = model.actor.get_action_dist_params(obs)
    prior_mean, prior_log_std = prior(obs)
    th.testing.assert_close(mean, prior_mean)
    th.testing.assert_close(log_std, prior_log_std)
    assert not any(p.requires_grad for p in model.flat_prior.parameters())
    _, reg = model._actions_and_regularizer(obs)
    assert reg.shape == (32, 1) and th.all(reg.abs() < 1e-5)

    with th.no_grad():  # move the actor off the prior: D is then the KL of the two Gaussians
        for p in model.actor.parameters():
            p.add_(0.3 * th.randn_like(p))
    mean, log_std, _ = model.actor.get_action_dist_params(obs)
    expected = kl_divergence(
        Independent(Normal(mean, log_std.exp()), 1), Independent(Normal(prior_mean, prior_log_std.exp()), 1)
    ).clamp(max=100.0)
    _, reg = model._actions_and_regularizer(obs)
    th.testing.assert_close(reg.ravel(), expected, rtol=1e-5, atol=1e-5)
    assert reg.mean() > 0.1


def test_flat_transitions_are_discounted_by_gamma(make_toy_env, monkeypatch):
    gamma, alpha, q_const = 0.9, 0.5, 2.0
    model = FlatPriorSAC(
        "MlpPolicy", _toy(make_toy_env), prior=_tiny_prior(), gamma=gamma, ent_coef=alpha, **{**SMALL, "learning_starts": 1000}
    )
    assert type(model.replay_buffer) is ReplayBuffer  # SB3's own buffer: no skill steps on a flat env
    rng = np.random.default_rng(0)
    for i in range(32):
        model.replay_buffer.add(
            rng.normal(size=(1, 4)),
            rng.normal(size=(1, 4)),
            rng.uniform(-1, 1, (1, 2)),
            np.array([rng.normal()]),
            np.array([i % 4 == 0]),
            [{}],
        )
    model.critic_target.forward = lambda obs, actions: (th.full((len(obs), 1), q_const),) * 2
    samples, targets = [], []
    sample = model.replay_buffer.sample
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *a, **kw: samples.append(sample(*a, **kw)) or samples[-1])
    mse = th.nn.functional.mse_loss
    monkeypatch.setattr(th.nn.functional, "mse_loss", lambda q, target: targets.append(target) or mse(q, target))
    model.set_logger(Logger(folder=None, output_formats=[]))
    actor_before = copy.deepcopy(model.actor)
    model.train(gradient_steps=1, batch_size=64)
    data = samples[0]
    with th.no_grad():
        mean, log_std, _ = actor_before.get_action_dist_params(data.next_observations)
        p_mean, p_log_std = model.flat_prior(data.next_observations)
        next_kl = kl_divergence(
            Independent(Normal(mean, log_std.exp()), 1), Independent(Normal(p_mean, p_log_std.exp()), 1)
        ).reshape(-1, 1)
    expected = data.rewards + (1 - data.dones) * gamma * (q_const - alpha * next_kl)
    th.testing.assert_close(targets[0], expected)
    assert data.discounts is None and 0 < data.dones.sum() < len(data.dones)


def test_warmup_actions_come_from_the_prior(make_toy_env):
    prior = _tiny_prior()
    with th.no_grad():  # a prior with a known output: u ~ N(1.2, e^-1.5) whatever the state
        last = prior.net.net[-1]
        last.weight.zero_()
        last.bias.copy_(th.tensor([1.2, -0.7, -1.5, -1.5]))
    model = FlatPriorSAC("MlpPolicy", _toy(make_toy_env), prior=prior, **{**SMALL, "learning_starts": 1000})
    model._last_obs = np.zeros((1, 4), np.float32)
    buffer_actions = np.concatenate([model._sample_action(1000)[1] for _ in range(400)])
    u = np.arctanh(buffer_actions)
    np.testing.assert_allclose(u.mean(0), [1.2, -0.7], atol=0.05)
    np.testing.assert_allclose(u.std(0), [np.exp(-1.5)] * 2, rtol=0.15)


def test_kitchen_pretrain_learn_save_load(kitchen_dataset, tmp_path):
    # The packaged config's data section (59-D observations, 9-D actions) on real kitchen episodes.
    prior_path = tmp_path / "flat_prior.pt"
    prior = pretrain_flat_prior(kitchen_dataset.path, prior_path, overrides={k: TINY_PRETRAIN[k] for k in ("net", "optim")})
    assert prior.metadata["config"]["data"]["obs_dim"] == 59  # the kitchen's config, found from the data's env
    env = make_kitchen_env(tasks=["microwave"], max_episode_steps=20)
    model = make_flat_prior_model(env, prior_path, target_divergence=2.0, **{**SMALL, "learning_starts": 20})
    model.learn(60)
    assert model.num_timesteps == 60 and model.num_env_steps == 60 and model.logger.name_to_value["train/n_updates"] > 0
    mean_after, _, _ = model.actor.get_action_dist_params(th.zeros(3, 59))
    assert not th.allclose(mean_after, model.flat_prior(th.zeros(3, 59))[0])  # the actor trained ...
    model.save(tmp_path / "agent.zip")
    prior_path.unlink()  # ... and nothing but the zip is needed from here on

    loaded = FlatPriorSAC.load(tmp_path / "agent.zip", env=env)
    obs = np.random.default_rng(1).normal(size=(32, 59)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    for key, value in loaded.policy.state_dict().items():
        assert th.equal(value, model.policy.state_dict()[key]), key
    assert (loaded.target_divergence, loaded.target_entropy, loaded.num_env_steps) == (2.0, -2.0, 60)
    # HeliosSAC's sibling, not its child: no skill model, no skill wrapper.
    assert not hasattr(loaded, "skill_model") and not hasattr(loaded, "wrap_env")
    assert isinstance(loaded, PriorRegularizedSAC) and not isinstance(loaded, HeliosSAC)
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded.num_timesteps == 80
    env.close()


def test_flat_prior_sac_refuses_bad_input(make_toy_env, toy_skill_model, tmp_path):
    prior = _tiny_prior()
    cases = [
        (dict(env=_toy(make_toy_env)), "needs prior="),
        (dict(env=_toy(make_toy_env, obs_dim=5), prior=prior), "4-D observations"),
        (dict(env=_toy(make_toy_env, action_bound=2.0), prior=prior), "RescaleAction"),
        (dict(env=SkillActionWrapper(_toy(make_toy_env), toy_skill_model), prior=prior), "remove the SkillActionWrapper"),
        (dict(env=_toy(make_toy_env), prior=prior, target_divergence="x"), "target_divergence"),
        (dict(env=_toy(make_toy_env), prior=3), "FlatActionPrior or the path"),
        (dict(env=_toy(make_toy_env), prior=toy_skill_model.save(tmp_path / "s.pt")), "it is a skill model"),
    ]
    for kwargs, match in cases:
        with pytest.raises(HeliosError, match=match):
            FlatPriorSAC("MlpPolicy", **kwargs)


# ---------------------------------------------------------------------------- BC
def _bc_data(n: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    return obs, np.tanh(obs @ np.array([[1.0, -0.5, 0.3, 0.2], [-0.4, 0.8, 0.0, -0.6]]).T).astype(np.float32)


@pytest.mark.parametrize("loss", ["nll", "mse"])
def test_bc_actor_matches_the_data(make_toy_env, loss):
    obs, act = _bc_data()
    model = SAC("MlpPolicy", _toy(make_toy_env), **SMALL)
    critic_before = copy.deepcopy(model.critic.state_dict())
    before = np.mean((model.predict(obs, deterministic=True)[0] - act) ** 2)
    history = bc_pretrain_actor(model, obs, act, epochs=15, batch_size=128, lr=3e-3, seed=0, loss=loss)
    after = np.mean((model.predict(obs, deterministic=True)[0] - act) ** 2)
    assert history[-1] < history[0] and after < 0.02 and after < 0.1 * before
    for key, value in model.critic.state_dict().items():  # the critics stay fresh
        assert th.equal(value, critic_before[key]), key
    assert not model.actor.optimizer.state  # SAC's own actor optimiser is untouched


def test_bc_model_warms_up_with_its_policy_then_learns(synthetic_dataset, make_toy_env, tmp_path):
    env = _toy(make_toy_env, 20, obs_dim=6)
    model = make_bc_model(
        env, synthetic_dataset.path, bc_epochs=10, bc_batch_size=64, bc_learning_rate=3e-3, **{**SMALL, "learning_starts": 30}
    )
    info = model.bc_info
    assert info["n_steps"] == 720 and info["loss_history"][-1] < info["loss_history"][0]
    with th.no_grad():  # a policy with a known output: u ~ N((1, -0.5), e^-3) whatever the state
        for head, bias in ((model.actor.mu, [1.0, -0.5]), (model.actor.log_std, [-3.0, -3.0])):
            head.weight.zero_()
            head.bias.copy_(th.tensor(bias))
    model.learn(25)  # warm-up only (learning_starts = 30): the buffer actions are the policy's own
    np.testing.assert_allclose(model.replay_buffer.actions[:25, 0], np.tile(np.tanh([1.0, -0.5]), (25, 1)), atol=0.2)
    model.learn(30, reset_num_timesteps=False)
    assert model.num_timesteps == 55 and model.logger.name_to_value["train/n_updates"] > 0
    model.save(tmp_path / "bc.zip")
    obs = np.random.default_rng(0).normal(size=(16, 6)).astype(np.float32)
    for cls in (SAC, BCSAC):  # an ordinary SAC zip
        loaded = cls.load(tmp_path / "bc.zip")
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert BCSAC.load(tmp_path / "bc.zip").bc_info["dataset_id"] == "tests/synthetic-v0"


def test_bc_refuses_bad_input(synthetic_dataset, make_toy_env):
    model = SAC("MlpPolicy", _toy(make_toy_env), **SMALL)
    obs, act = _bc_data(20)
    nan_obs = obs.copy()
    nan_obs[3, 1] = np.nan
    cases = [
        ((obs[:, :3], act), {}, "expects \\(N, 4\\)"),
        ((obs, act[:, :1]), {}, "expects \\(N, 2\\)"),
        ((obs[:10], act), {}, "10 observations for 20 actions"),
        ((nan_obs, act), {}, "NaN/inf"),
        ((obs, 1.5 * np.ones_like(act)), {}, "leave the env's action box"),
        ((obs, act), {"loss": "huber"}, "bc loss must be one of"),
        ((obs, act), {"epochs": 0}, "must be >= 1"),
    ]
    for args, kwargs, match in cases:
        with pytest.raises(HeliosError, match=match):
            bc_pretrain_actor(model, *args, **kwargs)
    with pytest.raises(HeliosError, match="data.obs_dim=4"):  # 6-D data for a 4-D env
        make_bc_model(_toy(make_toy_env), synthetic_dataset.path, bc_epochs=1, **SMALL)


def test_bc_on_the_kitchen(kitchen_dataset):
    env = make_kitchen_env(tasks=["microwave"], max_episode_steps=20)
    model = make_bc_model(env, kitchen_dataset.path, bc_epochs=3, bc_batch_size=32, **{**SMALL, "learning_starts": 20})
    assert model.bc_info["n_steps"] == 24 + 30 + 18 + 26
    model.learn(40)
    assert model.num_timesteps == 40 and model.logger.name_to_value["train/n_updates"] > 0
    env.close()
