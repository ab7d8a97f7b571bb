"""HeliosSAC: SAC in skill space, regularised towards the frozen skill prior instead of by entropy."""

from __future__ import annotations

import copy
import os
from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac.buffers import SkillReplayBuffer
from sb3_helios.helios_sac.policies import HeliosSACPolicy
from sb3_helios.helios_sac.prior_regularized import KL_ESTIMATORS, MAX_DIVERGENCE, REGULARIZATIONS, PriorRegularizedSAC
from sb3_helios.skills.skill_model import SkillModel

__all__ = ["KL_ESTIMATORS", "MAX_DIVERGENCE", "REGULARIZATIONS", "HeliosSAC"]


class HeliosSAC(PriorRegularizedSAC):
    """SAC over latent skills with the KL to a learned skill prior in place of the entropy.

    :class:`PriorRegularizedSAC`'s update with p(.|s) the skill prior: with D(s) = KL(pi(.|s) ||
    p(.|s)) (summed over latent dims, clamped to +-100): actor loss ``mean(alpha * D - min Q)``,
    critic target ``r + (1 - d) * gamma**k * (min Q' - alpha * D(s'))`` with k the env steps the
    skill ran, temperature loss ``-log_alpha * (D - delta)`` (SAC's rule with target_entropy = -delta).
    ``regularization="entropy"`` is plain entropy SAC in skill space (the SSP baseline).

    The env must be a :class:`SkillActionWrapper` (its steps report ``skill_steps``). SB3's
    counters (``total_timesteps``, ``learning_starts``, ``train_freq``, ``buffer_size``) count
    skill steps; env steps are logged as ``time/env_steps`` by :class:`SkillStatsCallback`,
    which :meth:`learn` adds.

    :param skill_model: the Phase I :class:`SkillModel` or the path of its artifact (not needed
        when loading: the zip holds its weights and spec).
    :param target_divergence: delta, the KL (nats, summed over latent dims) the temperature aims at.
    :param kl_estimator: ``"mc"`` (the reference default of SPIRL and HELIOS: ``n_kl_samples``
        reparametrised draws) or ``"analytic"`` (the closed form: same expectation, no noise).
    :param n_kl_samples: samples per state of the Monte-Carlo estimate.
    :param regularization: ``"prior"`` (HELIOS / SPIRL) or ``"entropy"`` (SSP: SAC's entropy,
        ``target_entropy`` applies, the actor starts untrained unless policy_kwargs say otherwise).
    :param prior_warmup: sample warm-up skills (before ``learning_starts``) from the prior instead
        of uniformly from the box; ``None`` = only with ``regularization="prior"``.
    :param policy_refill: the warm-up of a continued run (one already trained, e.g. loaded without its
        replay buffer) acts with the policy instead of the prior; a new run's warm-up is unchanged.
        :func:`sb3_helios.train.defer_training_to_refill` sets it.
    :param temperature_lr: Adam step size of the temperature's log alpha; ``None`` (default) uses
        ``learning_rate``, as SAC does. Log alpha moves about this much per update, so from alpha_0 = 1
        it needs ln(100) / temperature_lr updates to reach 0.01 (~15 k at 3e-4).
    :param gamma: discount per env step; a skill of k steps is discounted by gamma**k. The
        reference discounts 0.99 per skill, i.e. gamma = 0.99 ** (1 / L) per env step.
    The other parameters are SAC's; ``ent_coef`` defaults to ``"auto_1.0"`` (alpha_0 = 1).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": HeliosSACPolicy}
    policy: HeliosSACPolicy

    def __init__(
        self,
        policy: str | type[HeliosSACPolicy],
        env: GymEnv | str,
        skill_model: SkillModel | str | os.PathLike | None = None,
        target_divergence: float = 5.0,
        kl_estimator: str = "mc",
        n_kl_samples: int = 10,
        regularization: str = "prior",
        prior_warmup: bool | None = None,
        policy_refill: bool = False,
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
        if skill_model is not None and not isinstance(skill_model, SkillModel):
            skill_model = SkillModel.load(skill_model)
        # Used once by _setup_model, then the weights live in the policy (and in policy.pth).
        self._skill_model = skill_model
        self.skill_wrapper_kwargs: dict[str, Any] = {}
        super().__init__(
            policy, env, target_divergence=target_divergence, kl_estimator=kl_estimator, n_kl_samples=n_kl_samples,
            regularization=regularization, prior_warmup=prior_warmup, policy_refill=policy_refill,
            temperature_lr=temperature_lr,
            learning_rate=learning_rate, buffer_size=buffer_size, learning_starts=learning_starts,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            action_noise=action_noise, replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs, optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps, ent_coef=ent_coef, target_update_interval=target_update_interval,
            target_entropy=target_entropy, use_sde=use_sde, sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup, stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log, policy_kwargs=policy_kwargs, verbose=verbose, seed=seed,
            device=device, _init_setup_model=_init_setup_model,
        )  # fmt: skip

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        if self._skill_model is not None:
            self.policy_kwargs["skill_model_spec"] = self._skill_model.to_spec()
        if "skill_model_spec" not in self.policy_kwargs:
            raise HeliosError("HeliosSAC needs skill_model=<SkillModel or path of skill_model.pt>")
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, HeliosSACPolicy)):
            raise HeliosError(f"HeliosSAC needs a HeliosSACPolicy ('MlpPolicy'), got {self.policy_class}")
        self.policy_kwargs.setdefault("init_actor_from_prior", self.regularization == "prior")
        if self.env is not None:
            self._check_env()
        if self._vec_normalize_env is not None and self._vec_normalize_env.norm_obs:
            raise HeliosError("the skill prior normalises observations itself; use VecNormalize(norm_obs=False) (reward only)")
        if self.replay_buffer_class is None:
            self.replay_buffer_class = SkillReplayBuffer
        elif not issubclass(self.replay_buffer_class, SkillReplayBuffer):
            raise HeliosError(
                f"replay_buffer_class {self.replay_buffer_class.__name__} does not store skill steps; "
                "use (a subclass of) sb3_helios.helios_sac.SkillReplayBuffer"
            )
        if self.replay_buffer_kwargs.get("gamma", self.gamma) != self.gamma:
            raise HeliosError("replay_buffer_kwargs['gamma'] must equal gamma; set only gamma")
        self.replay_buffer_kwargs["gamma"] = self.gamma
        super()._setup_model()  # PriorRegularizedSAC's: target_entropy = -delta, then SAC's
        if self.ent_coef_optimizer is not None and self.policy.optimizer_kwargs.get("fused"):
            # SAC builds the temperature's Adam with torch's defaults; fused like the policy's.
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1), fused=True)
        if self._skill_model is not None:
            self.policy.load_skill_model(self._skill_model)
            self._skill_model = None

    def _check_env(self) -> None:
        """Refuse envs whose spaces do not fit the skill model; remember the skill wrapper's settings."""
        assert self.env is not None
        spec = self.policy_kwargs["skill_model_spec"]
        nz = int(spec["net_config"]["latent_dim"])
        act, obs = self.env.action_space, self.env.observation_space
        if not isinstance(act, spaces.Box) or act.shape != (nz,):
            raise HeliosError(
                f"the env's action space {act} is not the {nz}-D latent box of the skill model; wrap the env "
                "with SkillActionWrapper(env, skill_model) (or model.wrap_env(env))"
            )
        if not isinstance(obs, spaces.Box) or obs.shape != (int(spec["obs_dim"]),):
            raise HeliosError(
                f"the env's observation space {obs} does not match the skill model's {spec['obs_dim']}-D observations"
            )
        if not self.env.has_attr("skill_wrapper_config"):
            raise HeliosError(
                "HeliosSAC needs its env wrapped in SkillActionWrapper (the steps must report skill_steps); "
                "wrap it with SkillActionWrapper(env, skill_model)"
            )
        self.skill_wrapper_kwargs = dict(self.env.get_attr("skill_wrapper_config")[0])

    # ------------------------------------------------------------------ the skill model
    @property
    def skill_model(self) -> SkillModel:
        """The frozen skill model (prior, decoder, DPM) the policy holds."""
        return self.policy.skill_model

    def wrap_env(self, env: Any, **overrides: Any) -> SkillActionWrapper:
        """Wrap ``env`` in the SkillActionWrapper this model was trained with (a CPU copy of its skill model)."""
        kwargs = {**self.skill_wrapper_kwargs, **overrides}
        return SkillActionWrapper(env, copy.deepcopy(self.policy.skill_model).cpu(), **kwargs)

    # ------------------------------------------------------------------ saving
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_skill_model"]
