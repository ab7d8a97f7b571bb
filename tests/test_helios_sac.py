"""HeliosSAC: KL estimators, prior-initialised actor, warm-up, skill discounts, logging, refusals."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize
from torch.distributions import AffineTransform, Independent, Normal, TanhTransform, TransformedDistribution, kl_divergence

from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import (
    HeliosSAC,
    LeakyReLU02,
    SkillReplayBuffer,
    SkillStatsCallback,
    analytic_kl,
    monte_carlo_kl,
)

th.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SMALL = dict(batch_size=16, learning_starts=10, policy_kwargs=dict(net_arch=[32, 32]), seed=0)


class CaptureWriter(KVWriter):
    """Keeps every dump of the SB3 logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))

    def last(self, key: str) -> Any:
        return [d[key] for d in self.dumps if key in d][-1]


def _capture(model: HeliosSAC) -> CaptureWriter:
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    return writer


def _toy(make_toy_env, skill_model, limit: int = 12, **env_kwargs):
    return SkillActionWrapper(TimeLimit(make_toy_env(**env_kwargs), limit), skill_model)


def _gaussians(batch: int = 6, dim: int = 4, seed: int = 0):
    gen = th.Generator().manual_seed(seed)
    return (
        th.randn(batch, dim, generator=gen),
        0.5 * th.randn(batch, dim, generator=gen),
        th.randn(batch, dim, generator=gen),
        0.5 * th.randn(batch, dim, generator=gen),
    )


# ---------------------------------------------------------------------------- KL estimators
def test_analytic_kl_matches_torch():
    mean, log_std, p_mean, p_log_std = _gaussians()
    expected = kl_divergence(Independent(Normal(mean, log_std.exp()), 1), Independent(Normal(p_mean, p_log_std.exp()), 1))
    th.testing.assert_close(analytic_kl(mean, log_std, p_mean, p_log_std), expected)
    assert th.all(analytic_kl(mean, log_std, mean, log_std).abs() < 1e-6)


def test_monte_carlo_kl_converges_to_analytic():
    mean, log_std, p_mean, p_log_std = _gaussians(dim=10)
    th.manual_seed(0)
    estimate = monte_carlo_kl(mean, log_std, p_mean, p_log_std, n_samples=40_000)
    analytic = analytic_kl(mean, log_std, p_mean, p_log_std)
    th.testing.assert_close(estimate, analytic, rtol=0.03, atol=0.05)
    few = monte_carlo_kl(mean, log_std, p_mean, p_log_std, n_samples=2)
    assert not th.allclose(few, analytic, rtol=0.03, atol=0.05)  # the tolerance above is not vacuous


def test_monte_carlo_kl_is_the_squashed_log_ratio():
    """log pi(a) - log p(a) of squashed a = b tanh(u) (tanh-corrected densities) gives the same estimate."""
    mean, log_std, p_mean, p_log_std = (t.double() for t in _gaussians(dim=3))
    bound, n = 2.0, 50
    th.manual_seed(1)
    estimate = monte_carlo_kl(mean, log_std, p_mean, p_log_std, n_samples=n)
    th.manual_seed(1)
    noise = th.randn((n, *mean.shape), dtype=mean.dtype)
    u = mean + log_std.exp() * noise

    def squashed(m, ls):
        return Independent(TransformedDistribution(Normal(m, ls.exp()), [TanhTransform(), AffineTransform(0.0, bound)]), 1)

    actions = bound * th.tanh(u)
    # log_prob of a squashed distribution inverts the tanh; do it from u to keep float precision.
    log_pi = squashed(mean, log_std).log_prob(actions)
    log_p = squashed(p_mean, p_log_std).log_prob(actions)
    th.testing.assert_close(estimate, (log_pi - log_p).mean(0), rtol=1e-6, atol=1e-6)
    # and the Jacobian really is in each density: neither equals the plain Gaussian log-density
    assert not th.allclose(log_pi, Independent(Normal(mean, log_std.exp()), 1).log_prob(u))


# ---------------------------------------------------------------------------- the policy
def test_actor_starts_as_the_prior_and_skill_model_is_frozen(toy_skill_model, make_toy_env):
    model = HeliosSAC("MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model, **SMALL)
    policy = model.policy
    obs = th.randn(32, 4)
    policy.set_training_mode(True)  # BatchNorm of the prior copies must stay in eval mode anyway
    mean, log_std, _ = model.actor.get_action_dist_params(obs)
    prior_mean, prior_log_std = toy_skill_model.prior_params(obs)
    th.testing.assert_close(mean, prior_mean)
    th.testing.assert_close(log_std, prior_log_std)
    assert th.all(analytic_kl(mean, log_std, prior_mean, prior_log_std) < 1e-6)
    assert model.skill_model is policy.skill_model and policy.skill_model is not toy_skill_model
    assert not any(p.requires_grad for p in policy.skill_model.parameters())
    assert not policy.skill_model.training and not any(
        m.training for m in model.actor.modules() if isinstance(m, th.nn.BatchNorm1d)
    )

    skill_ids = {id(p) for p in policy.skill_model.parameters()}
    optimised = [
        p
        for opt in (model.actor.optimizer, model.critic.optimizer, model.ent_coef_optimizer)
        for group in opt.param_groups
        for p in group["params"]
    ]
    assert skill_ids.isdisjoint(id(p) for p in optimised)
    assert {id(p) for p in model.actor.parameters()} <= {id(p) for p in optimised}

    before = {k: v.clone() for k, v in policy.skill_model.state_dict().items()}
    model.learn(30)
    for key, value in policy.skill_model.state_dict().items():
        assert th.equal(value, before[key]), key
    mean_after, _, _ = model.actor.get_action_dist_params(obs)
    assert not th.allclose(mean_after, prior_mean)  # the actor did train


def test_default_critic_is_the_reference_mlp(toy_skill_model, make_toy_env):
    model = HeliosSAC("MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model)
    layers = list(model.critic.qf0)
    linear = [m for m in layers if isinstance(m, th.nn.Linear)]
    assert [m.out_features for m in linear] == [256] * 6 + [1]
    assert all(isinstance(m, LeakyReLU02) and m.negative_slope == 0.2 for m in layers[1:-1:2])
    assert model.ent_coef_optimizer is not None and th.exp(model.log_ent_coef).item() == pytest.approx(1.0)
    assert model.target_entropy == -5.0


# ---------------------------------------------------------------------------- warm-up
def _latent_moments(buffer_actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    latents = np.arctanh(np.clip(buffer_actions.astype(np.float64), -1 + 1e-7, 1 - 1e-7))
    return latents.mean(0), latents.std(0)


def test_warmup_skills_come_from_the_prior(toy_skill_model, make_toy_env):
    model = HeliosSAC(
        "MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model, **{**SMALL, "learning_starts": 1000}
    )
    obs = np.array([0.3, -0.7, 0.2, 1.0], np.float32)
    n = 6000
    model._last_obs = np.repeat(obs[None], n, axis=0)
    actions, buffer_actions = model._sample_action(model.learning_starts, n_envs=n)
    np.testing.assert_allclose(actions, 2.0 * buffer_actions, atol=1e-6)
    latent_mean, latent_std = _latent_moments(buffer_actions)
    mean, log_std = (t.detach().numpy()[0] for t in toy_skill_model.prior_params(th.as_tensor(obs[None])))
    std = np.exp(log_std)
    assert np.all(np.abs(latent_mean - mean) < 4 * std / np.sqrt(n) + 1e-3), (latent_mean, mean)
    np.testing.assert_allclose(latent_std, std, rtol=0.05)

    # without the prior (SSP baseline) the warm-up is SB3's uniform box sampling
    ssp = HeliosSAC(
        "MlpPolicy",
        _toy(make_toy_env, toy_skill_model),
        skill_model=toy_skill_model,
        regularization="entropy",
        **{**SMALL, "learning_starts": 1000},
    )
    ssp._last_obs = model._last_obs
    _, uniform = ssp._sample_action(ssp.learning_starts, n_envs=n)
    np.testing.assert_allclose(uniform.var(0), 1 / 3, rtol=0.08)  # U(-1, 1) has variance 1/3


def test_a_policy_refill_acts_with_the_trained_policy(toy_skill_model, make_toy_env):
    """With ``policy_refill``, a trained model's warm-up (an extension's refill) samples its actor;
    a new run's warm-up, or one without the flag, still samples the prior."""
    model = HeliosSAC(
        "MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model, **{**SMALL, "learning_starts": 1000}
    )
    latent_dim = model.action_space.shape[0]
    with th.no_grad():  # move the actor's mean away from the prior's: 0.5 per latent dim
        head = [m for m in model.actor.prior_net.modules() if isinstance(m, th.nn.Linear)][-1]
        assert head.out_features == 2 * latent_dim
        head.bias[:latent_dim] += 0.5
    obs = np.array([0.3, -0.7, 0.2, 1.0], np.float32)
    n = 6000
    model._last_obs = np.repeat(obs[None], n, axis=0)
    prior_mean = toy_skill_model.prior_params(th.as_tensor(obs[None]))[0].detach().numpy()[0]
    actor_mean, actor_log_std, _ = model.actor.get_action_dist_params(th.as_tensor(obs[None]))
    actor_mean, actor_std = actor_mean.detach().numpy()[0], actor_log_std.exp().detach().numpy()[0]
    np.testing.assert_allclose(actor_mean - prior_mean, 0.5, atol=1e-5)

    for policy_refill, n_updates, expected in ((True, 0, prior_mean), (False, 5, prior_mean), (True, 5, actor_mean)):
        model.policy_refill, model._n_updates = policy_refill, n_updates
        assert model.num_timesteps < model.learning_starts  # a warm-up step
        _, buffer_actions = model._sample_action(model.learning_starts, n_envs=n)
        mean, std = _latent_moments(buffer_actions)
        assert np.all(np.abs(mean - expected) < 0.05), (policy_refill, n_updates, mean, expected)
    np.testing.assert_allclose(std, actor_std, rtol=0.05)


# ---------------------------------------------------------------------------- skill discounts
def test_buffer_discounts_are_gamma_to_the_skill_steps():
    from gymnasium import spaces

    buf = SkillReplayBuffer(
        16, spaces.Box(-1, 1, (2,), np.float32), spaces.Box(-1, 1, (3,), np.float32), device="cpu", n_envs=2, gamma=0.9
    )
    for i in range(8):
        infos = [{"skill_steps": 3}, {"skill_steps": 1, "TimeLimit.truncated": True}]
        buf.add(
            np.full((2, 2), i), np.full((2, 2), i + 1), np.zeros((2, 3)), np.array([3.0, 1.0]), np.array([False, True]), infos
        )
    data = buf.sample(256)
    k = data.rewards.numpy().ravel()  # the reward was set to k
    np.testing.assert_allclose(data.discounts.numpy().ravel(), 0.9**k, rtol=1e-6)
    assert set(k) == {1.0, 3.0}
    assert np.all(data.dones.numpy() == 0)  # the truncated skill is not terminal
    with pytest.raises(HeliosError, match="skill_steps"):
        buf.add(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 3)), np.zeros(2), np.zeros(2), [{}, {}])


def test_wrapper_steps_reach_the_buffer(toy_skill_model, make_toy_env):
    # TimeLimit 4 with L = 3: every episode is a full skill (k = 3) and a cut one (k = 1).
    model = HeliosSAC(
        "MlpPolicy",
        _toy(make_toy_env, toy_skill_model, limit=4),
        skill_model=toy_skill_model,
        **{**SMALL, "learning_starts": 100},
    )
    model.learn(6)
    buf = model.replay_buffer
    np.testing.assert_array_equal(buf.skill_steps[:6, 0], [3, 1, 3, 1, 3, 1])
    np.testing.assert_array_equal(buf.timeouts[:6, 0], [0, 1, 0, 1, 0, 1])
    assert model.num_env_steps == 12


def test_discounts_reach_the_critic_target(toy_skill_model, make_toy_env, monkeypatch):
    gamma, alpha, q_const = 0.9, 0.5, 2.0
    model = HeliosSAC(
        "MlpPolicy",
        _toy(make_toy_env, toy_skill_model),
        skill_model=toy_skill_model,
        gamma=gamma,
        ent_coef=alpha,
        **{**SMALL, "learning_starts": 1000},
    )
    rng = np.random.default_rng(0)
    for i in range(32):
        k = 3 if i % 2 else 1
        model.replay_buffer.add(
            rng.normal(size=(1, 4)),
            rng.normal(size=(1, 4)),
            rng.uniform(-1, 1, (1, 3)),
            np.array([float(k)]),
            np.array([i % 4 == 0]),
            [{"skill_steps": k}],
        )
    # constant target critics: the target is r + (1 - d) * gamma**k * (q_const - alpha * D(s'))
    model.critic_target.forward = lambda obs, actions: (th.full((len(obs), 1), q_const),) * 2
    samples, targets = [], []
    sample = model.replay_buffer.sample
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *a, **kw: samples.append(sample(*a, **kw)) or samples[-1])
    mse = th.nn.functional.mse_loss
    monkeypatch.setattr(th.nn.functional, "mse_loss", lambda q, target: targets.append(target) or mse(q, target))
    _capture(model)  # train() logs; outside learn() the model has no logger yet
    actor_before = copy.deepcopy(model.actor)  # the target is computed before the actor's step
    model.train(gradient_steps=1, batch_size=64)

    data = samples[0]
    with th.no_grad():
        mean, log_std, _ = actor_before.get_action_dist_params(data.next_observations)
        next_kl = analytic_kl(mean, log_std, *model.policy.prior_params(data.next_observations)).reshape(-1, 1)
    k = data.rewards
    expected = k + (1 - data.dones) * gamma**k * (q_const - alpha * next_kl)
    th.testing.assert_close(targets[0], expected)
    assert set(k.ravel().tolist()) == {1.0, 3.0} and 0 < data.dones.sum() < len(k)


# ---------------------------------------------------------------------------- runs, logs, seeds
def test_subtasks_and_env_steps_are_logged(toy_skill_model, make_toy_env):
    # 9 env steps per episode (3 skills), two tasks completed at env steps 2 and 5.
    env = _toy(make_toy_env, toy_skill_model, limit=9, task_steps={2: "kettle", 5: "microwave"})
    model = HeliosSAC("MlpPolicy", env, skill_model=toy_skill_model, **SMALL)
    writer = _capture(model)
    model.learn(30, log_interval=1)
    assert writer.last("rollout/subtasks_mean") == 2.0
    assert writer.last("rollout/ep_env_len_mean") == 9.0
    assert writer.last("time/env_steps") == writer.last("time/total_timesteps") * 3
    assert model.num_env_steps == 90
    # the default estimator is the 10-sample MC KL: unbiased, but a draw can fall below 0 near pi = prior
    assert np.isfinite(writer.last("train/kl_prior")) and writer.last("train/kl_prior") > -1.0
    assert 0.0 < writer.last("train/alpha") < 1.0  # D < delta at first: alpha decreases from 1


def test_skill_stats_callback_stops_at_env_step_budget(toy_skill_model, make_toy_env):
    model = HeliosSAC("MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model, **SMALL)
    model.learn(1000, callback=SkillStatsCallback(max_env_steps=30))
    assert model.num_env_steps == 30 and model.num_timesteps == 10


def _params(model: HeliosSAC) -> dict[str, th.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("kl_estimator", ["analytic", "mc"])
def test_same_seed_same_updates(toy_skill_model, make_toy_env, kl_estimator):
    runs = []
    for seed in (0, 0, 1):
        model = HeliosSAC(
            "MlpPolicy",
            _toy(make_toy_env, toy_skill_model),
            skill_model=toy_skill_model,
            kl_estimator=kl_estimator,
            **{**SMALL, "seed": seed},
        )
        model.learn(25)
        assert model._n_updates == 15
        runs.append(_params(model))
    for key in runs[0]:
        assert th.equal(runs[0][key], runs[1][key]), key
    assert any(not th.equal(runs[0][k], runs[2][k]) for k in runs[0] if "critic." in k)


def test_temperature_lr_sets_the_step_of_log_alpha_alone(toy_skill_model, make_toy_env, tmp_path):
    """Adam's first step moves log alpha by its learning rate: ``temperature_lr`` sets that step (actor
    and critic keep ``learning_rate``), and a saved model keeps it."""
    steps, lrs = {}, {}
    for temperature_lr in (None, 3e-3):
        model = HeliosSAC("MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model,
                          temperature_lr=temperature_lr, **{**SMALL, "seed": 0})  # fmt: skip
        before = model.log_ent_coef.item()
        model.learn(SMALL["learning_starts"] + 1)  # the warm-up, then one update
        assert model._n_updates == 1
        steps[temperature_lr] = abs(model.log_ent_coef.item() - before)
        lrs[temperature_lr] = (model.ent_coef_optimizer.param_groups[0]["lr"], model.actor.optimizer.param_groups[0]["lr"])
    assert steps[None] == pytest.approx(model.learning_rate, rel=1e-3)
    assert steps[3e-3] == pytest.approx(3e-3, rel=1e-3)
    assert lrs[3e-3] == (3e-3, model.learning_rate) and lrs[None] == (model.learning_rate, model.learning_rate)
    model.save(tmp_path / "m.zip")
    assert HeliosSAC.load(tmp_path / "m.zip").temperature_lr == 3e-3


def test_the_reference_mc_estimator_is_the_default_of_helios_and_spirl():
    import inspect

    import yaml

    from sb3_helios.baselines import FlatPriorSAC
    from sb3_helios.train import config_dir

    for cls in (HeliosSAC, FlatPriorSAC):
        params = inspect.signature(cls.__init__).parameters
        assert params["kl_estimator"].default == "mc" and params["n_kl_samples"].default == 10
    for algo in ("helios", "spirl", "flat_prior"):
        config = yaml.safe_load((config_dir() / f"{algo}.yml").read_text())["FrankaKitchen-v1"]
        assert (config["kl_estimator"], config["n_kl_samples"]) == ("mc", 10), algo


def test_kitchen_run_with_mc_estimator(tiny_skill_model):
    env = SkillActionWrapper(make_kitchen_env(max_episode_steps=30), tiny_skill_model)
    model = HeliosSAC("MlpPolicy", env, skill_model=tiny_skill_model, n_kl_samples=4, **{**SMALL, "learning_starts": 20})
    assert model.kl_estimator == "mc"
    writer = _capture(model)
    model.learn(60, log_interval=1)  # 180 env steps
    assert model.num_env_steps == 180
    assert writer.last("rollout/subtasks_mean") == 0.0
    assert np.isfinite(writer.last("train/kl_prior")) and np.isfinite(writer.last("train/critic_loss"))


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_several_envs(toy_skill_model, make_toy_env, vec_cls):
    kwargs = dict(start_method="fork") if vec_cls is SubprocVecEnv else {}
    venv = vec_cls([lambda: _toy(make_toy_env, toy_skill_model, limit=5)] * 2, **kwargs)
    try:
        model = HeliosSAC("MlpPolicy", venv, skill_model=toy_skill_model, **SMALL)
        model.learn(24)
        assert model.replay_buffer.skill_steps.shape[1] == 2
        np.testing.assert_array_equal(model.replay_buffer.skill_steps[:4], [[3, 3], [2, 2], [3, 3], [2, 2]])
        assert model.num_env_steps == 60 and model._n_updates > 0
    finally:
        venv.close()


def test_entropy_regularisation_is_plain_sac_in_skill_space(toy_skill_model, make_toy_env):
    model = HeliosSAC(
        "MlpPolicy", _toy(make_toy_env, toy_skill_model), skill_model=toy_skill_model, regularization="entropy", **SMALL
    )
    assert not model.prior_warmup and model.target_entropy == -3.0  # SAC's "auto": -nz
    obs = th.randn(8, 4)
    mean, _, _ = model.actor.get_action_dist_params(obs)
    assert not th.allclose(mean, toy_skill_model.prior_params(obs)[0])  # not initialised from the prior
    writer = _capture(model)
    model.learn(30, log_interval=1)
    assert "train/kl_prior" not in {k for d in writer.dumps for k in d}
    assert np.isfinite(writer.last("train/entropy"))


# ---------------------------------------------------------------------------- refusals
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(kl_estimator="exact"), "kl_estimator"),
        (dict(regularization="kl"), "regularization"),
        (dict(n_kl_samples=0), "n_kl_samples"),
        (dict(temperature_lr=0.0), "temperature_lr"),
        (dict(target_entropy=-3.0), "target_divergence"),
        (dict(use_sde=True), "gSDE"),
        (dict(n_steps=3), "n_steps"),
        (dict(replay_buffer_class=ReplayBuffer), "skill steps"),
        (dict(policy_kwargs=dict(net_arch=dict(pi=[64], qf=[64]))), r"net_arch\['pi'\]"),
        (dict(skill_model=None), "needs skill_model"),
    ],
)
def test_refuses_bad_arguments(toy_skill_model, make_toy_env, kwargs, match):
    kwargs = {"skill_model": toy_skill_model, **kwargs}
    with pytest.raises(HeliosError, match=match):
        HeliosSAC("MlpPolicy", _toy(make_toy_env, toy_skill_model), **kwargs)


def test_refuses_envs_that_do_not_fit(toy_skill_model, make_skill_model, make_toy_env):
    with pytest.raises(HeliosError, match="latent box"):
        HeliosSAC("MlpPolicy", make_toy_env(), skill_model=toy_skill_model)  # not skill-wrapped
    with pytest.raises(HeliosError, match="wrapped in SkillActionWrapper"):  # right spaces, no skill steps
        HeliosSAC("MlpPolicy", make_toy_env(action_dim=3), skill_model=toy_skill_model)
    other = make_skill_model(obs_dim=4, action_dim=2, latent_dim=5)
    with pytest.raises(HeliosError, match="latent box"):
        HeliosSAC("MlpPolicy", _toy(make_toy_env, other), skill_model=toy_skill_model)
    with pytest.raises(HeliosError, match="norm_obs=False"):
        HeliosSAC(
            "MlpPolicy", VecNormalize(DummyVecEnv([lambda: _toy(make_toy_env, toy_skill_model)])), skill_model=toy_skill_model
        )
    # reward-only normalisation is fine
    HeliosSAC(
        "MlpPolicy",
        VecNormalize(DummyVecEnv([lambda: _toy(make_toy_env, toy_skill_model)]), norm_obs=False),
        skill_model=toy_skill_model,
        **SMALL,
    )
