"""The plain Phase I gradient step and the plain HeliosSAC update: the references the library is measured and tested against.

One place for each: ``bench/pretrain_throughput.py`` and ``bench/train_throughput.py`` time them
as the baselines and ``tests/test_speed_equivalence.py`` checks the library's step, networks and
update against them (all import this file).

:func:`plain_helios_update` is HeliosSAC's update written the SB3-SAC way, as it was before
the speed work: two regulariser calls (so two prior forward passes), ``.item()`` per logged value,
weight gradients of the critic in the actor's backward pass, ``polyak_update``; with
:func:`plain_sac_optimizers`, torch's for-loop Adam.

:func:`plain_pretrain_step` is the Phase I step as it was before the speed work, written out on the parameters of
the library's modules (so the same weights), with the networks' forward passes as they were
then (:func:`plain_encode`, :func:`plain_decode`, :func:`plain_prior`): each observation
normaliser normalises every entry and then selects its features, the decoder's first layer runs
on ``concat(s_t, z)`` with z repeated per step, every LeakyReLU makes a new tensor; and torch's
for-loop RAdam:

sample a batch, encode, z ~ q, decode every one of the L known states under z, the prior on
s_0, the DPM responsibilities of z (numpy, float64) when a DPM is set, the loss,
``zero_grad()``, backward, RAdam step, one ``float`` of the loss.

This is a test oracle and a baseline, not a second implementation to keep in step with the
library: the library's networks are ``sb3_helios/skills/networks.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3.common.utils import polyak_update
from torch import nn
from torch.nn import functional as F

from sb3_helios.skills.losses import skill_loss


def plain_normalize(norm: Any, obs: torch.Tensor) -> torch.Tensor:
    """``ObsNormalizer`` as before the speed work: normalise every entry, then select the features."""
    out = (obs - norm.mean) / norm.std
    return out if norm.features is None else out.index_select(-1, norm.features)


def plain_mlp(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` with every LeakyReLU out of place."""
    for layer in net:
        x = F.leaky_relu(x, layer.negative_slope) if isinstance(layer, nn.LeakyReLU) else layer(x)
    return x


def plain_encode(enc: Any, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(mu, log_std) of ``SkillEncoder`` the plain way (``nn.GRU`` / ``nn.LSTM`` over the window)."""
    x = actions
    if enc.use_states:
        x = torch.cat([actions, plain_normalize(enc.obs_norm, states[:, : actions.shape[1]])], dim=-1)
    out, _ = enc.rnn(x)
    mu, log_std = enc.head(out[:, -1]).chunk(2, dim=-1)
    return mu, log_std.clamp(*enc.log_std_bounds)


def plain_decode(dec: Any, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """``SkillDecoder`` the plain way: the MLP on ``concat(s, z)``, obs (N, S) and z (N, nz)."""
    out = plain_mlp(dec.net, torch.cat([plain_normalize(dec.obs_norm, obs), z], dim=-1))
    return torch.tanh(out) if dec.squash else out


def plain_prior(prior: Any, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(mu, log_std) of ``SkillPrior`` the plain way."""
    mu, log_std = plain_mlp(prior.net, plain_normalize(prior.obs_norm, obs)).chunk(2, dim=-1)
    return mu, log_std.clamp(*prior.log_std_bounds)


def plain_reconstruct(model: Any, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The window's reconstruction the plain way: z repeated on each of the first L states."""
    length = model.horizon
    obs = states[:, :length].reshape(-1, states.shape[-1])
    return plain_decode(model.decoder, obs, z.repeat_interleave(length, dim=0)).reshape(states.shape[0], length, -1)


def plain_optimizer(model: torch.nn.Module, lr: float, weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """torch's RAdam with the for-loop update (``foreach=False``), the optimiser of the plain step."""
    return torch.optim.RAdam(model.parameters(), lr=lr, weight_decay=weight_decay, foreach=False)


def plain_pretrain_step(trainer: Any, optimizer: torch.optim.Optimizer, generator: torch.Generator) -> float:
    """One Phase I gradient step of ``trainer`` (a ``pretrain._Trainer``) written out; returns the loss.

    Draws from ``generator`` (the batch) and torch's global stream (z ~ q) in the library's order,
    so the same seeds give the same batch and the same noise as ``_Trainer.train_epoch``.
    """
    cfg, model = trainer.cfg, trainer.model
    model.train()
    states, actions = trainer.train.sample(cfg.optim.batch_size, generator)
    states, actions = states.to(trainer.device), actions.to(trainer.device)
    mu, log_std = plain_encode(model.encoder, states, actions)
    z = mu + torch.exp(log_std) * torch.randn_like(mu)
    recon = plain_reconstruct(model, states, z)
    prior_mu, prior_log_std = plain_prior(model.prior, states[:, 0])
    dpm_args = {}
    if trainer.dpm is not None:
        resp = trainer.dpm.predict_proba(z.detach().cpu().numpy().astype(np.float64))
        dpm_args = dict(
            dpm_means=torch.as_tensor(np.asarray(trainer.dpm.means_), dtype=torch.float32, device=mu.device),
            dpm_variances=torch.as_tensor(np.asarray(trainer.dpm.covariances_), dtype=torch.float32, device=mu.device),
            responsibilities=torch.as_tensor(resp, dtype=torch.float32, device=mu.device),
        )
    loss = skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, cfg.loss, **dpm_args)
    optimizer.zero_grad()
    loss.total.backward()
    if cfg.optim.grad_clip_norm is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip_norm)
    optimizer.step()
    return float(loss.total.detach())


# ------------------------------------------------------------------------------------ Phase II
def plain_helios_update(model: Any, gradient_steps: int, batch_size: int) -> dict[str, float]:
    """``gradient_steps`` of HeliosSAC's update (``model``: a PriorRegularizedSAC) written out; the means it would log."""
    logs: dict[str, list[float]] = {"alpha": [], "actor_loss": [], "critic_loss": [], "reg": [], "ent_coef_loss": []}
    model.policy.set_training_mode(True)
    optimizers = [model.actor.optimizer, model.critic.optimizer]
    if model.ent_coef_optimizer is not None:
        optimizers += [model.ent_coef_optimizer]
    model._update_learning_rate(optimizers)
    if model.temperature_lr is not None and model.ent_coef_optimizer is not None:
        for group in model.ent_coef_optimizer.param_groups:
            group["lr"] = model.temperature_lr
    for gradient_step in range(gradient_steps):
        data = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
        discounts = data.discounts if data.discounts is not None else model.gamma
        actions_pi, reg = model._actions_and_regularizer(data.observations)
        with torch.no_grad():
            next_actions, next_reg = model._actions_and_regularizer(data.next_observations)
        logs["reg"].append(reg.mean().item())
        if model.ent_coef_optimizer is not None and model.log_ent_coef is not None:
            alpha = torch.exp(model.log_ent_coef.detach())
            alpha_loss = -(model.log_ent_coef * (reg + model.target_entropy).detach()).mean()
            logs["ent_coef_loss"].append(alpha_loss.item())
            model.ent_coef_optimizer.zero_grad()
            alpha_loss.backward()
            model.ent_coef_optimizer.step()
        else:
            alpha = model.ent_coef_tensor
        logs["alpha"].append(alpha.item())
        with torch.no_grad():
            next_q = torch.cat(model.critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = torch.min(next_q, dim=1, keepdim=True)
            target_q = data.rewards + (1 - data.dones) * discounts * (next_q - alpha * next_reg)
        current_q = model.critic(data.observations, data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
        logs["critic_loss"].append(critic_loss.item())
        model.critic.optimizer.zero_grad()
        critic_loss.backward()
        model.critic.optimizer.step()
        q_pi = torch.cat(model.critic(data.observations, actions_pi), dim=1)
        min_q_pi, _ = torch.min(q_pi, dim=1, keepdim=True)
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


def plain_sac_optimizers(model: Any) -> None:
    """Replace ``model``'s optimisers by torch's default (for-loop) Adam, with their current state and rates."""
    owners = ((model.actor, "optimizer", model.actor.parameters()), (model.critic, "optimizer", model.critic.parameters()),
              (model, "ent_coef_optimizer", [model.log_ent_coef]))  # fmt: skip
    for owner, name, params in owners:
        old = getattr(owner, name)
        if old is None:
            continue
        new = torch.optim.Adam(params, lr=old.param_groups[0]["lr"], foreach=False)
        new.load_state_dict(old.state_dict())
        for group in new.param_groups:  # load_state_dict copies the group settings, fused=True included
            group["fused"], group["foreach"] = False, False
        setattr(owner, name, new)
