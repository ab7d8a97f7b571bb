"""The plain Phase I gradient step: the reference the optimised step is measured and tested against.

One place for it: ``bench/pretrain_throughput.py`` times it as the baseline and
``tests/test_speed_equivalence.py`` checks the library's step against it (both import this file).
It is the step as it was before issue 17, written out with the public module forwards (which
the speed work leaves untouched: ``SkillEncoder`` runs ``nn.GRU``, ``SkillDecoder`` and
``SkillPrior`` their ``nn.Sequential``) and torch's for-loop RAdam:

sample a batch, encode, z ~ q, decode every one of the L known states under z (z repeated per
step and concatenated to the states), the prior on s_0, the DPM responsibilities of z (numpy,
float64) when a DPM is set, the loss, ``zero_grad()``, backward, RAdam step, one ``float`` of
the loss.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sb3_helios.skills.losses import skill_loss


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
    mu, log_std = model.encoder(states, actions)
    z = mu + torch.exp(log_std) * torch.randn_like(mu)
    length = model.horizon
    obs = states[:, :length].reshape(-1, states.shape[-1])
    recon = model.decoder(obs, z.repeat_interleave(length, dim=0)).reshape(actions.shape)
    prior_mu, prior_log_std = model.prior(states[:, 0])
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
