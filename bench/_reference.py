"""The plain Phase I gradient step: the reference the library's step is measured and tested against.

One place for it: ``bench/pretrain_throughput.py`` times it as the baseline and
``tests/test_speed_equivalence.py`` checks the library's step and networks against it (both
import this file). It is the step as it was before issue 17, written out on the parameters of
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
from torch import nn
from torch.nn import functional as F

from sb3_helios.skills.losses import skill_loss


def plain_normalize(norm: Any, obs: torch.Tensor) -> torch.Tensor:
    """``ObsNormalizer`` as before issue 17: normalise every entry, then select the features."""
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
