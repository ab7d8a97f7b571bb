"""Phase II of the flat-prior baseline: SAC on raw actions regularised towards a single-step action prior.

:class:`FlatPriorSAC` is HeliosSAC's update (:class:`~sb3_helios.helios_sac.prior_regularized.PriorRegularizedSAC`)
on the raw env, with D = KL(pi(.|s) || p(.|s)) summed over the action dimensions in place of the
entropy, the actor initialised from the prior and warm-up actions drawn from it. The prior,
:class:`~sb3_helios.baselines.flat_action_prior.FlatActionPrior`, is fit in Phase I
(:mod:`sb3_helios.baselines.flat_action_prior`).

SAC's actor emits ``a = tanh(u)`` on a [-1, 1] box, so the prior and the policy are Gaussians
over the same variable u and the analytic KL is the exact KL of the two squashed policies.

Saved FlatPriorSAC zips name their policy class as ``sb3_helios.baselines.flat_prior.FlatPriorSACPolicy``
(SB3 cloudpickles ``policy_class`` by reference), so it must stay defined in this module.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch import nn

from sb3_helios.baselines.flat_action_prior import PRIOR_NAME, FlatActionPrior, as_flat_prior
from sb3_helios.common.errors import HeliosError
from sb3_helios.helios_sac.policies import (
    LeakyReLU02,
    PriorRegularizedSACPolicy,
    sac_policy_kwargs,
)
from sb3_helios.helios_sac.prior_regularized import PriorRegularizedSAC
from sb3_helios.skills.networks import SkillPrior


# --------------------------------------------------------------------------- Phase II: the policy
class FlatPriorSACPolicy(PriorRegularizedSACPolicy):
    """SAC policy on raw actions: actor initialised from the flat prior, SAC's critics, the frozen prior.

    The prior is a frozen submodule, so its weights travel in ``policy.pth`` and a saved
    :class:`FlatPriorSAC` zip needs no other file; its architecture is rebuilt from
    ``flat_prior_spec`` (plain data, kept in ``policy_kwargs``).

    :param flat_prior_spec: :meth:`FlatActionPrior.to_spec`; FlatPriorSAC fills it in.
    :param init_actor_from_prior: start the actor as an exact copy of the prior network; else only
        its observation normaliser is copied.
    :param net_arch: the critic's hidden layers (a list, or ``dict(qf=[...])``); default 6 x 256.
        The actor's architecture is the prior's.
    :param activation_fn: the critic's activation; default LeakyReLU(0.2).
    """

    spec_name = "flat_prior_spec"
    prior_attr = "flat_prior"
    actor_source = "the flat prior"
    missing_spec_message = "FlatPriorSACPolicy needs flat_prior_spec (FlatPriorSAC sets it from prior=...)"
    sde_message = "FlatPriorSAC does not support gSDE (use_sde=True): its actor is the prior's Gaussian"
    flat_prior: FlatActionPrior

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        flat_prior_spec: dict[str, Any] | None = None,
        init_actor_from_prior: bool = True,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = LeakyReLU02,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            flat_prior_spec,
            init_actor_from_prior,
            net_arch,
            use_sde,
            **sac_policy_kwargs(locals()),
        )

    def _build_prior(self, spec: dict[str, Any]) -> FlatActionPrior:
        prior = FlatActionPrior.from_spec(spec)
        check_flat_spaces(self.observation_space, self.action_space, prior.obs_dim, prior.action_dim)
        return prior

    def _make_actor_network(self) -> SkillPrior:
        return self.flat_prior.make_network()

    def _prior_network(self, prior: nn.Module) -> SkillPrior:
        return prior.net  # type: ignore[return-value]

    def load_flat_prior(self, prior: FlatActionPrior) -> None:
        """Copy ``prior``'s weights into the frozen submodule and (re)initialise the actor from it."""
        self.load_prior(prior)


def check_flat_spaces(obs_space: spaces.Space, act_space: spaces.Space, obs_dim: int, action_dim: int) -> None:
    """Refuse spaces that are not the prior's flat observation and its [-1, 1] action box."""
    if not isinstance(obs_space, spaces.Box) or obs_space.shape != (obs_dim,):
        raise HeliosError(
            f"the observation space {obs_space} does not match the flat prior's {obs_dim}-D observations; "
            "use the env's flat observation vector (the one its domain's factory makes, DomainSpec.make_env)"
        )
    if not isinstance(act_space, spaces.Box) or act_space.shape != (action_dim,):
        raise HeliosError(f"the action space {act_space} is not the flat prior's {action_dim}-D action box")
    if not (np.allclose(act_space.low, -1.0) and np.allclose(act_space.high, 1.0)):
        raise HeliosError(
            f"the action space {act_space} is not the [-1, 1] box the flat prior models; "
            "wrap the env in gymnasium.wrappers.RescaleAction(env, -1, 1) and rescale the data alike"
        )


# --------------------------------------------------------------------------- Phase II: the algorithm
class FlatPriorSAC(PriorRegularizedSAC):
    """SAC on raw (flat) actions with D = KL(pi(.|s) || p(.|s)) to a single-step action prior in place of the entropy.

    :class:`PriorRegularizedSAC`'s update (HeliosSAC's sibling) on the raw env: actor loss
    ``mean(alpha * D - min Q)``, critic target ``r + (1 - d) * gamma * (min Q' - alpha * D(s'))``
    (one env step per transition, so SB3's plain :class:`ReplayBuffer` and the discount gamma),
    temperature loss ``-log_alpha * (D - delta)``. D is summed over the action dimensions and
    clamped to +-100. Warm-up actions (before ``learning_starts``) are drawn from the prior.

    :param prior: the :class:`FlatActionPrior` or the path of its artifact (not needed when
        loading: the zip holds its weights and spec).
    :param target_divergence: delta, the KL (nats per env step, summed over action dims) the
        temperature aims at.
    :param kl_estimator: ``"mc"`` (reference default, ``n_kl_samples`` reparametrised draws) or ``"analytic"``.
    :param prior_warmup: sample warm-up actions from the prior instead of uniformly from the box.
    :param temperature_lr: Adam step size of log alpha (``None``: ``learning_rate``; see :class:`PriorRegularizedSAC`).
    The other parameters are SAC's, checked as the parent checks them (no gSDE, no n-step returns,
    ``target_divergence`` instead of ``target_entropy``); ``ent_coef`` defaults to ``"auto_1.0"``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": FlatPriorSACPolicy}
    policy: FlatPriorSACPolicy  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[FlatPriorSACPolicy],
        env: GymEnv | str,
        prior: FlatActionPrior | str | os.PathLike | None = None,
        target_divergence: float = 1.0,
        kl_estimator: str = "mc",
        n_kl_samples: int = 10,
        prior_warmup: bool = True,
        temperature_lr: float | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto_1.0",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # Used once by _setup_model, then the weights live in the policy (and in policy.pth).
        self._flat_prior = None if prior is None else as_flat_prior(prior)
        super().__init__(
            policy, env, target_divergence=target_divergence, kl_estimator=kl_estimator,
            n_kl_samples=n_kl_samples, regularization="prior", prior_warmup=prior_warmup,
            temperature_lr=temperature_lr,
            learning_rate=learning_rate, buffer_size=buffer_size, learning_starts=learning_starts,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            action_noise=action_noise, replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs, optimize_memory_usage=optimize_memory_usage, n_steps=n_steps,
            ent_coef=ent_coef, target_update_interval=target_update_interval, target_entropy=target_entropy,
            use_sde=use_sde, sde_sample_freq=sde_sample_freq, use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log, policy_kwargs=policy_kwargs, verbose=verbose, seed=seed,
            device=device, _init_setup_model=_init_setup_model,
        )  # fmt: skip

    def _setup_model(self) -> None:
        if self._flat_prior is not None:
            self.policy_kwargs["flat_prior_spec"] = self._flat_prior.to_spec()
        if "flat_prior_spec" not in self.policy_kwargs:
            raise HeliosError(f"FlatPriorSAC needs prior=<FlatActionPrior or path of {PRIOR_NAME}>")
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, FlatPriorSACPolicy)):
            raise HeliosError(f"FlatPriorSAC needs a FlatPriorSACPolicy ('MlpPolicy'), got {self.policy_class}")
        if self.env is not None:
            self._check_env()
        if self._vec_normalize_env is not None and self._vec_normalize_env.norm_obs:
            raise HeliosError("the flat prior normalises observations itself; use VecNormalize(norm_obs=False) (reward only)")
        super()._setup_model()  # PriorRegularizedSAC's: target_entropy = -delta, then SAC's (plain ReplayBuffer)
        if self._flat_prior is not None:
            self.policy.load_flat_prior(self._flat_prior)
            self._flat_prior = None

    def _check_env(self) -> None:
        """Refuse envs whose spaces do not fit the prior, and skill-wrapped envs."""
        assert self.env is not None
        spec = self.policy_kwargs["flat_prior_spec"]
        if self.env.has_attr("skill_wrapper_config"):
            raise HeliosError("FlatPriorSAC acts on the raw env's actions; remove the SkillActionWrapper (or use HeliosSAC)")
        check_flat_spaces(self.env.observation_space, self.env.action_space, int(spec["obs_dim"]), int(spec["action_dim"]))

    @property
    def flat_prior(self) -> FlatActionPrior:
        """The frozen action prior the policy holds."""
        return self.policy.flat_prior

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_flat_prior"]


def make_flat_prior_model(
    env: GymEnv, prior: FlatActionPrior | str | os.PathLike, policy: str = "MlpPolicy", **hyperparams: Any
) -> FlatPriorSAC:
    """A new :class:`FlatPriorSAC` on ``env`` (a flat env: raw actions, no skill wrapper) regularised towards ``prior``.

    :param hyperparams: FlatPriorSAC / SAC keyword arguments (a ``zoo_configs/flat_prior.yml``
        entry without the zoo keys such as ``n_timesteps``).
    """
    return FlatPriorSAC(policy, env, prior=prior, **hyperparams)
