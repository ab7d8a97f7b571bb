"""The fast update paths give the numbers of plain, straightforward implementations of the same update.

``plain_helios_update`` is HeliosSAC's update written the SB3-SAC way (two regulariser calls, one
prior forward per batch, ``.item()`` per loss, weight gradients of the critic in the actor's
backward pass, for-loop Adam, ``polyak_update``); ``plain_pretrain_step`` is one Phase I step with
for-loop RAdam. Each test runs the library's path and the plain one from the same weights, data
and random streams and compares every parameter afterwards.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import HeliosSAC
from sb3_helios.skills.losses import skill_loss

# The fused Adam and the batched prior forward round differently from the plain path.
TOL = dict(rtol=1e-5, atol=1e-6)
# RAdam's step lr * m / sqrt(v) magnifies the rounding differences of foreach and for-loop code
# where v is small (seen: 1.3e-6 after 6 steps on weights of size ~0.1).
PRETRAIN_TOL = dict(rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------------------------ Phase II
def plain_helios_update(model: HeliosSAC, gradient_steps: int, batch_size: int) -> dict[str, float]:
    """HeliosSAC's update as two regulariser calls and SB3-SAC's loop (the implementation before issue 17).

    Returns the means it would log.
    """
    logs: dict[str, list[float]] = {"alpha": [], "actor_loss": [], "critic_loss": [], "reg": [], "ent_coef_loss": []}
    model.policy.set_training_mode(True)
    optimizers = [model.actor.optimizer, model.critic.optimizer]
    if model.ent_coef_optimizer is not None:
        optimizers += [model.ent_coef_optimizer]
    model._update_learning_rate(optimizers)
    for gradient_step in range(gradient_steps):
        data = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
        discounts = data.discounts if data.discounts is not None else model.gamma
        actions_pi, reg = model._actions_and_regularizer(data.observations)
        with th.no_grad():
            next_actions, next_reg = model._actions_and_regularizer(data.next_observations)
        logs["reg"].append(reg.mean().item())
        if model.ent_coef_optimizer is not None and model.log_ent_coef is not None:
            alpha = th.exp(model.log_ent_coef.detach())
            alpha_loss = -(model.log_ent_coef * (reg + model.target_entropy).detach()).mean()
            logs["ent_coef_loss"].append(alpha_loss.item())
            model.ent_coef_optimizer.zero_grad()
            alpha_loss.backward()
            model.ent_coef_optimizer.step()
        else:
            alpha = model.ent_coef_tensor
        logs["alpha"].append(alpha.item())
        with th.no_grad():
            next_q = th.cat(model.critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            target_q = data.rewards + (1 - data.dones) * discounts * (next_q - alpha * next_reg)
        current_q = model.critic(data.observations, data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
        logs["critic_loss"].append(critic_loss.item())
        model.critic.optimizer.zero_grad()
        critic_loss.backward()
        model.critic.optimizer.step()
        q_pi = th.cat(model.critic(data.observations, actions_pi), dim=1)
        min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
        actor_loss = (alpha * reg - min_q_pi).mean()
        logs["actor_loss"].append(actor_loss.item())
        model.actor.optimizer.zero_grad()
        actor_loss.backward()
        model.actor.optimizer.step()
        if gradient_step % model.target_update_interval == 0:
            polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
            polyak_update(model.batch_norm_stats, model.batch_norm_stats_target, 1.0)
    model._n_updates += gradient_steps
    return {k: float(np.mean(v)) for k, v in logs.items() if v}


def plain_optimizers(model: HeliosSAC) -> None:
    """Replace the model's optimisers by torch's default (for-loop) Adam, with their current state."""
    for owner, name, params in ((model.actor, "optimizer", model.actor.parameters()),
                                (model.critic, "optimizer", model.critic.parameters()),
                                (model, "ent_coef_optimizer", [model.log_ent_coef])):
        old = getattr(owner, name)
        if old is None:
            continue
        new = th.optim.Adam(params, lr=old.param_groups[0]["lr"], foreach=False)
        new.load_state_dict(old.state_dict())
        setattr(owner, name, new)


def _model(toy_skill_model, make_toy_env, **kwargs) -> HeliosSAC:
    env = SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)
    model = HeliosSAC("MlpPolicy", env, skill_model=toy_skill_model, batch_size=32, learning_starts=10_000,
                      policy_kwargs=dict(net_arch=[64, 64]), seed=0, **kwargs)
    model.learn(80)  # warm-up skills only: fills the buffer, trains nothing
    model.set_logger(configure(None, []))
    return model


def _state(model: HeliosSAC) -> dict[str, th.Tensor]:
    out = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    if model.log_ent_coef is not None:
        out["log_ent_coef"] = model.log_ent_coef.detach().clone()
    return out


@pytest.mark.parametrize("kwargs", [
    dict(kl_estimator="mc"), dict(kl_estimator="analytic"), dict(kl_estimator="mc", ent_coef=0.05),
    dict(regularization="entropy"), dict(kl_estimator="mc", target_update_interval=2),
], ids=["mc", "analytic", "fixed-alpha", "entropy", "target-every-2"])
def test_helios_update_matches_the_plain_update(toy_skill_model, make_toy_env, kwargs):
    fast = _model(toy_skill_model, make_toy_env, **kwargs)
    plain = _model(toy_skill_model, make_toy_env, **kwargs)
    assert fast.policy.optimizer_kwargs.get("fused") is True  # the default this test covers
    plain_optimizers(plain)
    start = _state(fast)
    for key, value in _state(plain).items():
        assert th.equal(value, start[key]), key
    for calls in range(2):  # two train() calls of 3 gradient steps: Adam moments carry over
        for model, update in ((fast, fast.train), (plain, lambda g, b: plain_helios_update(plain, g, b))):
            np.random.seed(100 + calls)  # the replay buffer samples with numpy's global stream
            th.manual_seed(200 + calls)
            update(3, 32)
    after, expected = _state(fast), _state(plain)
    moved = [k for k in expected if not th.equal(expected[k], start[k])]
    assert any("actor." in k for k in moved) and any("critic." in k for k in moved)
    assert any("critic_target." in k for k in moved)
    for key in expected:
        th.testing.assert_close(after[key], expected[key], **TOL, msg=lambda m, key=key: f"{key}: {m}")
    assert fast._n_updates == plain._n_updates == 6


@pytest.mark.parametrize("regularization", ["prior", "entropy"])
def test_helios_update_logs_the_plain_values(toy_skill_model, make_toy_env, regularization):
    """One host copy after the loop logs the means that the plain update's per-step ``.item()`` calls give."""
    fast = _model(toy_skill_model, make_toy_env, regularization=regularization)
    plain = _model(toy_skill_model, make_toy_env, regularization=regularization)
    plain_optimizers(plain)
    for model in (fast, plain):
        np.random.seed(0)
        th.manual_seed(0)
        if model is fast:
            model.train(4, 32)
        else:
            expected = plain_helios_update(model, 4, 32)
    logged = dict(fast.logger.name_to_value)
    reg_key = "train/kl_prior" if regularization == "prior" else "train/entropy"
    sign = 1.0 if regularization == "prior" else -1.0
    pairs = {"train/alpha": expected["alpha"], "train/ent_coef": expected["alpha"],
             "train/actor_loss": expected["actor_loss"], "train/critic_loss": expected["critic_loss"],
             reg_key: sign * expected["reg"], "train/ent_coef_loss": expected["ent_coef_loss"]}
    for key, value in pairs.items():
        assert logged[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    assert logged["train/n_updates"] == 4


# ------------------------------------------------------------------------------------ Phase I
def plain_pretrain_step(trainer, optimizer: th.optim.Optimizer, generator: th.Generator) -> float:
    """One Phase I gradient step written out: sample, encode, z ~ q, reconstruct, prior, loss, RAdam."""
    cfg = trainer.cfg
    model = trainer.model
    model.train()
    states, actions = trainer.train.sample(cfg.optim.batch_size, generator)
    mu, log_std = model.encoder(states, actions)
    z = mu + th.exp(log_std) * th.randn_like(mu)
    length = model.horizon
    obs = states[:, :length].reshape(-1, states.shape[-1])
    recon = model.decoder(obs, z.repeat_interleave(length, dim=0)).reshape(actions.shape)
    prior_mu, prior_log_std = model.prior(states[:, 0])
    dpm_args = {}
    if trainer.dpm is not None:
        resp = trainer.dpm.predict_proba(z.detach().numpy().astype(np.float64))
        dpm_args = dict(dpm_means=th.as_tensor(np.asarray(trainer.dpm.means_), dtype=th.float32),
                        dpm_variances=th.as_tensor(np.asarray(trainer.dpm.covariances_), dtype=th.float32),
                        responsibilities=th.as_tensor(resp, dtype=th.float32))
    loss = skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, cfg.loss, **dpm_args)
    optimizer.zero_grad()
    loss.total.backward()
    optimizer.step()
    return float(loss.total.detach())


def _trainer(seed: int = 0):
    from conftest import synthetic_episodes

    from sb3_helios.data.minari_data import Episodes, SkillWindows
    from sb3_helios.skills.pretrain import _Trainer, load_config
    from sb3_helios.skills.skill_model import SkillModel

    episodes = synthetic_episodes(n_episodes=6, length=40)
    eps = Episodes([o for o, _ in episodes], [a for _, a in episodes], list(range(6)), "synthetic")
    cfg = load_config("kitchen", {"data": {"obs_dim": 6, "action_dim": 2},
                                  "net": {"latent_dim": 3, "horizon": 4, "hidden_size": 32, "decoder_layers": 2,
                                          "prior_layers": 2, "obs_features": None},
                                  "optim": {"batch_size": 16, "steps_per_epoch": 3}})
    th.manual_seed(seed)
    model = SkillModel(6, 2, cfg.net)
    model.set_obs_normalization(*eps.obs_stats())
    return _Trainer(cfg, SkillWindows(eps, cfg.net.horizon), None, model, th.device("cpu"), seed)


@pytest.mark.parametrize("with_dpm", [False, True], ids=["normal-kl", "dpm-kl"])
def test_pretrain_step_matches_the_plain_step(with_dpm):
    fast, plain = _trainer(), _trainer()
    if with_dpm:
        from sb3_helios.skills.dpm import DirichletProcessMixture

        rng = np.random.default_rng(0)
        latents = np.r_[rng.normal(-1, 0.3, (200, 3)), rng.normal(1, 0.3, (200, 3))]
        dpm = DirichletProcessMixture(random_state=0, min_birth_atoms=50).fit(latents)
        fast.set_dpm(dpm)
        plain.set_dpm(dpm)
    optimizer = th.optim.RAdam(plain.model.parameters(), lr=plain.cfg.optim.lr, foreach=False)
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    for epoch in range(2):  # RAdam's moments carry over from one epoch to the next
        th.manual_seed(10 + epoch)
        fast.train_epoch(th.Generator().manual_seed(20 + epoch))
        th.manual_seed(10 + epoch)
        gen = th.Generator().manual_seed(20 + epoch)
        for _ in range(plain.steps_per_epoch):
            plain_pretrain_step(plain, optimizer, gen)
    after, expected = fast.model.state_dict(), plain.model.state_dict()
    assert any(not th.equal(expected[k], start[k]) for k in expected if k.startswith("encoder."))
    for key in expected:  # parameters and BatchNorm running statistics
        th.testing.assert_close(after[key], expected[key], **PRETRAIN_TOL, msg=lambda m, key=key: f"{key}: {m}")


# ------------------------------------------------------------------------------------ overlap
def _overlap_model(toy_skill_model, make_toy_env, vec: str = "dummy", seed: int = 0) -> HeliosSAC:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_helios.helios_sac.overlap import subproc_vec_env

    def factory():
        return SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)

    env = DummyVecEnv([factory]) if vec == "dummy" else subproc_vec_env([factory], start_method="fork")
    return HeliosSAC("MlpPolicy", env, skill_model=toy_skill_model, batch_size=16, learning_starts=10,
                     policy_kwargs=dict(net_arch=[32, 32]), seed=seed)


def _updates_at_each_action(model: HeliosSAC) -> list[int]:
    """Wrap ``policy.predict`` to record how many updates the policy had when it picked each action."""
    seen: list[int] = []
    predict = model.policy.predict

    def recording(*args, **kwargs):
        seen.append(model._n_updates)
        return predict(*args, **kwargs)

    model.policy.predict = recording  # type: ignore[method-assign]
    return seen


def test_overlapped_actions_lag_the_exact_ones_by_one_update(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import PrefetchVecEnv, enable_overlap

    exact = _overlap_model(toy_skill_model, make_toy_env)
    fast = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
    seen_exact, seen_fast = _updates_at_each_action(exact), _updates_at_each_action(fast)
    exact.learn(30)
    fast.learn(30)
    assert isinstance(fast.env, PrefetchVecEnv) and not fast.env.pending
    assert type(fast).__name__ == "OverlappedHeliosSAC" and isinstance(fast, HeliosSAC)
    # The policy acts from step 11 on (warm-up: the prior); exact: after update k it picks action k + 11.
    assert seen_exact == list(range(20))
    assert seen_fast == [0] + list(range(19))  # the first action after warm-up is sent before update 1
    assert fast._n_updates == exact._n_updates == 20 and fast.num_timesteps == exact.num_timesteps == 30
    assert fast.num_env_steps == exact.num_env_steps == 90
    buf = fast.replay_buffer
    # Stored transitions chain: each next observation is the following observation (within episodes).
    chain = ~buf.dones[: buf.pos - 1, 0].astype(bool)
    np.testing.assert_array_equal(buf.next_observations[: buf.pos - 1][chain], buf.observations[1: buf.pos][chain])


def test_overlapped_runs_repeat_under_a_seed_and_save_as_plain(toy_skill_model, make_toy_env, tmp_path):
    from sb3_helios.helios_sac.overlap import enable_overlap

    runs = []
    for _ in range(2):
        model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
        model.learn(25)
        runs.append({k: v.clone() for k, v in model.policy.state_dict().items()})
    for key in runs[0]:
        assert th.equal(runs[0][key], runs[1][key]), key
    model.save(tmp_path / "agent.zip")
    loaded = HeliosSAC.load(tmp_path / "agent.zip")
    assert type(loaded) is HeliosSAC and "_ahead" not in vars(loaded)
    model.learn(5, reset_num_timesteps=False)  # a second learn() continues without a stale step
    assert model.num_timesteps == 30 and not model.env.pending


def test_overlapped_collection_in_a_worker_process(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env, vec="subproc"))
    try:
        model.learn(30)
        assert model._n_updates == 20 and model.num_env_steps == 90
        assert model.env.venv.__class__.__name__ == "SubprocVecEnv" and not model.env.pending
    finally:
        model.env.close()


def test_overlap_is_for_off_policy_algorithms(make_toy_env):
    from stable_baselines3 import PPO

    from sb3_helios.common.errors import HeliosError
    from sb3_helios.helios_sac.overlap import enable_overlap

    with pytest.raises(HeliosError, match="off-policy"):
        enable_overlap(PPO("MlpPolicy", make_toy_env(), n_steps=8, batch_size=8))


def test_a_learn_stopped_in_its_update_continues_with_the_step_under_way(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
    update = model.train
    calls = {"n": 0}

    def failing_update(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return update(*args, **kwargs)

    model.train = failing_update  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        model.learn(30)
    assert model.env.pending and model._ahead is not None  # sent before the update that stopped
    del model.train
    model.learn(30 - model.num_timesteps, reset_num_timesteps=False)
    assert model.num_timesteps == 30 and not model.env.pending


def test_flat_sac_overlaps_too(make_toy_env):
    from stable_baselines3 import SAC

    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(SAC("MlpPolicy", TimeLimit(make_toy_env(), 12), batch_size=16, learning_starts=10,
                               policy_kwargs=dict(net_arch=[32, 32]), seed=0))
    seen = _updates_at_each_action(model)
    model.learn(30)
    assert type(model).__name__ == "OverlappedSAC" and model._n_updates == 20
    assert seen == [0] + list(range(19))  # SAC's policy acts after learning_starts, one update behind
