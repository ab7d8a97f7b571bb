"""Phase I losses: reconstruction, the DPM (or N(0, I)) KL on q(z|a) and the prior KL.

``L = zeta1 * NLL(recon, a) + zeta2 * KL_dpm + zeta3 * KL(q.detach() || p(z|s_0))`` with

``KL_dpm_i = sum_k r_ik KL(q(z|a_i) || N(m_k, V_k))``: responsibilities ``r_ik`` of the
posterior sample ``z_i`` and the component parameters are constants, so the gradient reaches
only the encoder. Before the first DPM fit (and for SPIRL) the middle term is KL to N(0, I).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F

from sb3_helios.common.errors import HeliosError
from sb3_helios.skills.skill_model import gaussian_kl

REDUCTIONS = ("sum", "mean")


def _reduce_latent(kl: torch.Tensor, reduction: str) -> torch.Tensor:
    """Reduce elementwise KL (B, nz) over the latent dims, then average over the batch."""
    if reduction == "sum":
        return kl.sum(dim=-1).mean()
    if reduction == "mean":
        return kl.mean()
    raise HeliosError(f"KL reduction must be one of {REDUCTIONS}, not {reduction!r}")


def kl_standard_normal(mu: torch.Tensor, log_std: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """KL(N(mu, std^2) || N(0, I)) of (B, nz) diagonal Gaussians, reduced to a scalar."""
    zeros = torch.zeros_like(mu)
    return _reduce_latent(gaussian_kl(mu, log_std, zeros, zeros), reduction)


def kl_mixture(
    mu: torch.Tensor,
    log_std: torch.Tensor,
    means: torch.Tensor,
    variances: torch.Tensor,
    responsibilities: torch.Tensor,
    reduction: str = "sum",
) -> torch.Tensor:
    """``sum_k r_ik KL(N(mu_i, std_i^2) || N(m_k, V_k))`` averaged over the batch.

    :param mu: (B, nz) posterior means.
    :param log_std: (B, nz) posterior log standard deviations.
    :param means: (K, nz) component means (treated as constants).
    :param variances: (K, nz) diagonal component variances (constants).
    :param responsibilities: (B, K) component responsibilities (constants).
    :param reduction: ``"sum"`` (reference HELIOS) or ``"mean"`` over the latent dims.
    """
    means = means.detach().to(mu)
    log_std_k = 0.5 * torch.log(variances.detach().to(mu))
    resp = responsibilities.detach().to(mu)
    if means.shape != log_std_k.shape or means.shape[-1] != mu.shape[-1] or resp.shape != (mu.shape[0], means.shape[0]):
        raise HeliosError(
            f"DPM shapes do not fit the latent: means {tuple(means.shape)}, variances {tuple(log_std_k.shape)}, "
            f"responsibilities {tuple(resp.shape)} for a posterior of {tuple(mu.shape)}"
        )
    # (B, K, nz) elementwise KL of every sample to every component.
    kl = gaussian_kl(mu[:, None], log_std[:, None], means[None], log_std_k[None])
    if reduction not in REDUCTIONS:
        raise HeliosError(f"KL reduction must be one of {REDUCTIONS}, not {reduction!r}")
    kl = kl.sum(dim=-1) if reduction == "sum" else kl.mean(dim=-1)
    return (resp * kl).sum(dim=-1).mean()


def kl_prior(
    mu_q: torch.Tensor,
    log_std_q: torch.Tensor,
    mu_p: torch.Tensor,
    log_std_p: torch.Tensor,
    reduction: str = "mean",
) -> torch.Tensor:
    """KL(q.detach() || p(z|s_0)): trains the prior toward the posterior, never the encoder."""
    return _reduce_latent(gaussian_kl(mu_q.detach(), log_std_q.detach(), mu_p, log_std_p), reduction)


#: Reconstruction losses of :class:`LossConfig`.
REC_LOSSES = ("nll", "mse")
#: The constant of a unit-variance Gaussian's NLL per action entry.
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


@dataclass
class LossConfig:
    """Weights and reductions of the three terms (reference values as defaults).

    :param rec_loss: ``"nll"`` (reference): NLL of a unit-variance Gaussian on the actions,
        ``0.5 * (a_hat - a)**2 + 0.5 * log(2 pi)`` averaged over batch x time x action dims;
        ``"mse"``: the plain mean squared error (twice the NLL's gradient: it halves the
        effective beta), the former default.
    :param rec_weight: zeta1, weight of the reconstruction term.
    :param kl_weight: zeta2 = beta, weight of the DPM / N(0, I) KL.
    :param prior_weight: zeta3, weight of KL(q.detach() || p(z|s_0)).
    :param dpm_kl_reduction: latent reduction of the DPM KL (reference HELIOS: sum).
    :param normal_kl_reduction: latent reduction of the N(0, I) KL (reference SPIRL: mean).
    :param prior_kl_reduction: latent reduction of the prior KL (reference SPIRL: mean).
    """

    rec_loss: str = "nll"
    rec_weight: float = 1.0
    kl_weight: float = 5e-4
    prior_weight: float = 1.0
    dpm_kl_reduction: str = "sum"
    normal_kl_reduction: str = "mean"
    prior_kl_reduction: str = "mean"

    def __post_init__(self) -> None:
        if self.rec_loss not in REC_LOSSES:
            raise HeliosError(f"loss.rec_loss must be one of {REC_LOSSES}, not {self.rec_loss!r}")
        for name in ("dpm_kl_reduction", "normal_kl_reduction", "prior_kl_reduction"):
            if getattr(self, name) not in REDUCTIONS:
                raise HeliosError(f"loss.{name} must be one of {REDUCTIONS}, not {getattr(self, name)!r}")
        for name in ("rec_weight", "kl_weight", "prior_weight"):
            if getattr(self, name) < 0:
                raise HeliosError(f"loss.{name} must be >= 0, not {getattr(self, name)}")


def reconstruction_loss(recon: torch.Tensor, actions: torch.Tensor, kind: str = "nll") -> torch.Tensor:
    """Mean reconstruction loss of the actions: unit-variance Gaussian NLL or plain MSE."""
    mse = F.mse_loss(recon, actions)
    return 0.5 * mse + HALF_LOG_2PI if kind == "nll" else mse


class SkillLoss(NamedTuple):
    """The total loss and its unweighted terms."""

    total: torch.Tensor
    rec: torch.Tensor
    kl: torch.Tensor
    prior: torch.Tensor


def skill_loss(
    recon: torch.Tensor,
    actions: torch.Tensor,
    mu: torch.Tensor,
    log_std: torch.Tensor,
    prior_mu: torch.Tensor,
    prior_log_std: torch.Tensor,
    config: LossConfig,
    dpm_means: torch.Tensor | None = None,
    dpm_variances: torch.Tensor | None = None,
    responsibilities: torch.Tensor | None = None,
) -> SkillLoss:
    """The Phase I objective; with no DPM parameters the middle term is KL to N(0, I)."""
    rec = reconstruction_loss(recon, actions, config.rec_loss)
    if dpm_means is None:
        kl = kl_standard_normal(mu, log_std, config.normal_kl_reduction)
    else:
        if dpm_variances is None or responsibilities is None:
            raise HeliosError("the DPM KL needs component means, variances and responsibilities")
        kl = kl_mixture(mu, log_std, dpm_means, dpm_variances, responsibilities, config.dpm_kl_reduction)
    prior = kl_prior(mu, log_std, prior_mu, prior_log_std, config.prior_kl_reduction)
    total = config.rec_weight * rec + config.kl_weight * kl + config.prior_weight * prior
    return SkillLoss(total, rec, kl, prior)
