"""PriorRegularizedSAC: SAC with the divergence to a frozen prior in place of the entropy, the parent of HeliosSAC and FlatPriorSAC.

The algorithm side of :class:`~sb3_helios.helios_sac.policies.PriorRegularizedSACPolicy`: the
update (:meth:`PriorRegularizedSAC.train`), the prior-sampled warm-up and the env-step counting
are shared; a subclass says where its prior comes from and which envs it acts on (HeliosSAC: a
skill model in skill space; FlatPriorSAC: an action prior on raw actions), as sb3-contrib's
algorithms subclass ``OffPolicyAlgorithm``.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_helios.common.errors import HeliosError
from sb3_helios.helios_sac.callbacks import SkillStatsCallback
from sb3_helios.helios_sac.policies import PriorRegularizedSACPolicy, analytic_kl, monte_carlo_kl

SelfPriorRegularizedSAC = TypeVar("SelfPriorRegularizedSAC", bound="PriorRegularizedSAC")

KL_ESTIMATORS = ("analytic", "mc")
REGULARIZATIONS = ("prior", "entropy")
#: The reference clamps the divergence to this range.
MAX_DIVERGENCE = 100.0


class PriorRegularizedSAC(SAC):
    """SAC with D(s) = KL(pi(.|s) || p(.|s)) to a frozen prior in place of log pi (``regularization="prior"``).

    Actor loss ``mean(alpha * D - min Q)``, critic target ``r + (1 - d) * gamma**k * (min Q' -
    alpha * D(s'))`` (k: env steps of the transition, 1 without a skill buffer), temperature loss
    ``-log_alpha * (D - delta)`` (SAC's rule with target_entropy = -delta); D is clamped to +-100.
    The policy must be a :class:`PriorRegularizedSACPolicy` (its ``prior_params`` give p(.|s)).

    :param target_divergence: delta, the KL (nats, summed over action dims) the temperature aims at.
    :param kl_estimator: ``"mc"`` (``n_kl_samples`` reparametrised draws) or ``"analytic"`` (closed form).
    :param n_kl_samples: samples per state of the Monte-Carlo estimate.
    :param regularization: ``"prior"`` or ``"entropy"`` (SAC's own entropy: ``target_entropy`` applies).
    :param prior_warmup: sample warm-up actions (before ``learning_starts``) from the prior instead
        of uniformly from the box; ``None`` = only with ``regularization="prior"``.
    :param policy_refill: the warm-up of a continued run acts with the policy instead of the prior.
    :param temperature_lr: Adam step size of the temperature's log alpha; ``None`` (default) uses
        ``learning_rate``, as SAC does. Log alpha moves about this much per update, so from alpha_0 = 1
        it needs ln(100) / temperature_lr updates to reach 0.01 (~15 k at 3e-4).
    The other parameters are SAC's (no gSDE, no n-step returns).
    """

    policy: PriorRegularizedSACPolicy

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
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
        if regularization not in REGULARIZATIONS:
            raise HeliosError(f"regularization must be one of {REGULARIZATIONS}, got {regularization!r}")
        if kl_estimator not in KL_ESTIMATORS:
            raise HeliosError(f"kl_estimator must be one of {KL_ESTIMATORS}, got {kl_estimator!r}")
        if int(n_kl_samples) < 1:
            raise HeliosError(f"n_kl_samples must be at least 1, got {n_kl_samples}")
        try:
            target_divergence = float(target_divergence)
        except (TypeError, ValueError):
            target_divergence = float("nan")
        if not np.isfinite(target_divergence):
            raise HeliosError(f"target_divergence must be a finite number, got {target_divergence}")
        if regularization == "prior" and target_entropy != "auto":
            raise HeliosError("with regularization='prior' set target_divergence, not target_entropy")
        if use_sde:
            raise HeliosError(f"{type(self).__name__} does not support gSDE (use_sde=True): its actor is the prior's Gaussian")
        if n_steps != 1:
            raise HeliosError(
                f"{type(self).__name__} does not combine n-step returns (n_steps > 1) with its transitions; use n_steps=1"
            )
        self.target_divergence = float(target_divergence)
        self.kl_estimator = kl_estimator
        self.n_kl_samples = int(n_kl_samples)
        self.regularization = regularization
        self.prior_warmup = (regularization == "prior") if prior_warmup is None else bool(prior_warmup)
        self.policy_refill = bool(policy_refill)
        if temperature_lr is not None and not (np.isfinite(float(temperature_lr)) and float(temperature_lr) > 0):
            raise HeliosError(f"temperature_lr must be a positive number (or None: the learning rate), got {temperature_lr}")
        #: Adam step size of log alpha (None: ``learning_rate``, as SB3's SAC).
        self.temperature_lr = None if temperature_lr is None else float(temperature_lr)
        #: Env steps taken so far (kept up to date by SkillStatsCallback; saved with the model).
        self.num_env_steps = 0
        # SB3 keeps (and edits) these dicts as given; copies keep the caller's untouched.
        policy_kwargs = dict(policy_kwargs or {})
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        """SAC's setup, with the temperature aiming at the divergence delta (``regularization="prior"``)."""
        if self.regularization == "prior":
            # SAC's temperature rule -log_alpha * (log_prob + target_entropy) becomes
            # -log_alpha * (D - delta) once D stands where log_prob stood.
            self.target_entropy = -self.target_divergence
        super()._setup_model()

    # ------------------------------------------------------------------ the regulariser
    def _actions_and_regularizer(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Squashed actions a ~ pi(.|obs) and, per state, the term that stands where SAC has log pi(a|s).

        ``"prior"``: D = KL(pi(.|s) || p(.|s)) of the pre-tanh Gaussians, clamped to +-100;
        ``"entropy"``: log pi(a|s) (SAC itself).
        """
        mean, log_std, _ = self.actor.get_action_dist_params(obs)
        actions, log_prob = self.actor.action_dist.log_prob_from_params(mean, log_std)
        if self.regularization == "entropy":
            return actions, log_prob.reshape(-1, 1)
        prior_mean, prior_log_std = self.policy.prior_params(obs)
        return actions, self._divergence(mean, log_std, prior_mean, prior_log_std)

    def _divergence(self, mean: th.Tensor, log_std: th.Tensor, prior_mean: th.Tensor, prior_log_std: th.Tensor) -> th.Tensor:
        """D = KL(pi || prior) per state (the configured estimator), clamped to +-100, as a column."""
        if self.kl_estimator == "analytic":
            divergence = analytic_kl(mean, log_std, prior_mean, prior_log_std)
        else:
            divergence = monte_carlo_kl(mean, log_std, prior_mean, prior_log_std, self.n_kl_samples)
        return divergence.clamp(-MAX_DIVERGENCE, MAX_DIVERGENCE).reshape(-1, 1)

    def _regularized_actions(self, obs: th.Tensor, next_obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`_actions_and_regularizer` of ``obs`` (with gradients) and of ``next_obs`` (without).

        The same values, and the same draws in the same order, as two calls; the frozen prior
        sees both batches in one forward pass (it draws nothing, its BatchNorm is in eval mode).
        """
        if self.regularization == "entropy":
            actions_pi, reg = self._actions_and_regularizer(obs)
            with th.no_grad():
                next_actions, next_reg = self._actions_and_regularizer(next_obs)
            return actions_pi, reg, next_actions, next_reg
        mean, log_std, _ = self.actor.get_action_dist_params(obs)
        actions_pi = self.actor.action_dist.actions_from_params(mean, log_std)  # log pi is not needed
        prior_mean, prior_log_std = self.policy.prior_params(th.cat([obs, next_obs]))
        n = obs.shape[0]
        reg = self._divergence(mean, log_std, prior_mean[:n], prior_log_std[:n])
        with th.no_grad():
            next_mean, next_log_std, _ = self.actor.get_action_dist_params(next_obs)
            next_actions = self.actor.action_dist.actions_from_params(next_mean, next_log_std)
            next_reg = self._divergence(next_mean, next_log_std, prior_mean[n:], prior_log_std[n:])
        return actions_pi, reg, next_actions, next_reg

    # ------------------------------------------------------------------ the update
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's update with D(s) in place of log pi (see the class docstring).

        Written for speed, with the numbers of the plain SB3-style update (``tests/test_speed_equivalence.py``
        compares them): the frozen prior runs once on ``[obs; next_obs]``; the actor loss back-propagates
        through the critic with the critic's parameters frozen (their gradients from that pass were
        discarded by the next ``zero_grad`` anyway); the logged scalars stay tensors until one copy
        after the loop (no host sync inside the step); the target update is two foreach calls.
        """
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        # _update_learning_rate set every optimizer to learning_rate; the temperature may have its own.
        # (A zip saved before temperature_lr existed loads with __init__'s None, so the attribute is always there.)
        if self.temperature_lr is not None and self.ent_coef_optimizer is not None:
            for group in self.ent_coef_optimizer.param_groups:
                group["lr"] = self.temperature_lr
        critic_params = list(self.critic.parameters())
        target_params = list(self.critic_target.parameters())

        # Per step: alpha, actor loss, critic loss, mean reg (and the temperature loss, if learnt).
        logged: list[th.Tensor] = []
        for gradient_step in range(gradient_steps):
            # 1. Sample. Rewards are sums over the skill's k env steps, discounts gamma**k; a buffer
            #    without discounts (flat actions, one env step each) discounts by gamma, as SAC does.
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = data.discounts if data.discounts is not None else self.gamma

            # 2. The swap: reg(s) is D(s) = KL(pi || prior) (or SAC's log pi for "entropy"); it
            #    stands where SAC has log pi in the temperature, critic-target and actor losses.
            actions_pi, reg, next_actions, next_reg = self._regularized_actions(data.observations, data.next_observations)
            step_logs = [reg.detach().mean()]

            # 3. Temperature: -log_alpha * (reg + target_entropy), target_entropy = -delta for the prior.
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                alpha = th.exp(self.log_ent_coef.detach())
                alpha_loss = -(self.log_ent_coef * (reg + self.target_entropy).detach()).mean()
                step_logs.append(alpha_loss.detach())
                self.ent_coef_optimizer.zero_grad()
                alpha_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                alpha = self.ent_coef_tensor

            # 4. Critic: target r + (1 - d) * gamma**k * (min Q'(s', a') - alpha * reg(s')).
            with th.no_grad():
                next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q, _ = th.min(next_q, dim=1, keepdim=True)
                target_q = data.rewards + (1 - data.dones) * discounts * (next_q - alpha * next_reg)
            current_q = self.critic(data.observations, data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
            assert isinstance(critic_loss, th.Tensor)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # 5. Actor: mean(alpha * reg(s) - min Q(s, a)), a ~ pi. The gradient flows through the
            #    critic to the actions only: no weight gradients of the critic are formed.
            for param in critic_params:
                param.requires_grad_(False)
            try:
                q_pi = th.cat(self.critic(data.observations, actions_pi), dim=1)
                min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
                actor_loss = (alpha * reg - min_q_pi).mean()
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
            finally:
                for param in critic_params:
                    param.requires_grad_(True)
            self.actor.optimizer.step()
            logged.append(th.stack([alpha.reshape(()), actor_loss.detach(), critic_loss.detach(), *step_logs]))

            # 6. Target critics (SB3's polyak_update: target * (1 - tau) + tau * param, in place).
            if gradient_step % self.target_update_interval == 0:
                with th.no_grad():
                    th._foreach_mul_(target_params, 1 - self.tau)
                    th._foreach_add_(target_params, critic_params, alpha=self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        # 7. Log (one device-to-host copy for the whole call).
        values = th.stack(logged).double().cpu().numpy() if logged else np.full((0, 4), np.nan)
        alphas, actor_losses, critic_losses, regs = (values[:, i] for i in range(4))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/alpha", np.mean(alphas))
        self.logger.record("train/ent_coef", np.mean(alphas))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if self.regularization == "prior":
            self.logger.record("train/kl_prior", np.mean(regs))
        else:
            self.logger.record("train/entropy", -np.mean(regs))
        if values.shape[1] > 4:
            self.logger.record("train/ent_coef_loss", np.mean(values[:, 4]))

    # ------------------------------------------------------------------ rollouts
    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Before ``learning_starts`` draw u ~ p(.|s) and act b * tanh(u) (with ``prior_warmup``); else SAC's.

        A refill (``policy_refill`` and a policy already trained) acts with the policy throughout.
        """
        if self.policy_refill and self._n_updates > 0:
            return super()._sample_action(0, action_noise, n_envs)  # SAC acts with its policy from its threshold on
        if not (self.prior_warmup and self.num_timesteps < learning_starts):
            return super()._sample_action(learning_starts, action_noise, n_envs)
        assert self._last_obs is not None, "self._last_obs was not set"
        obs, _ = self.policy.obs_to_tensor(self._last_obs)
        with th.no_grad():
            mean, log_std = self.policy.prior_params(obs)  # type: ignore[arg-type]
            u = mean + log_std.exp() * th.randn_like(mean)
        # Box coordinates in [-1, 1], as SAC stores them; same squashing as the actor.
        scaled_action = th.tanh(u).cpu().numpy().reshape(n_envs, -1)
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def learn(
        self: SelfPriorRegularizedSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPriorRegularizedSAC:
        """SAC's ``learn`` (``total_timesteps`` in agent steps) with a :class:`SkillStatsCallback` added (env steps, subtasks)."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=self._with_skill_stats(callback, reset_num_timesteps),
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,  # TensorBoard runs named HeliosSAC_1, FlatPriorSAC_1
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _with_skill_stats(self, callback: MaybeCallback, reset_num_timesteps: bool) -> BaseCallback:
        if reset_num_timesteps:
            self.num_env_steps = 0
        if callback is None:
            callbacks: list[BaseCallback] = []
        elif isinstance(callback, list):
            callbacks = list(callback)
        elif isinstance(callback, BaseCallback):
            callbacks = [callback]
        else:
            callbacks = [ConvertCallback(callback)]

        def has_stats(cbs: list[BaseCallback]) -> bool:
            return any(
                isinstance(c, SkillStatsCallback) or (isinstance(c, CallbackList) and has_stats(c.callbacks)) for c in cbs
            )

        if not has_stats(callbacks):
            callbacks.insert(0, SkillStatsCallback(stats_window_size=self._stats_window_size))
        return CallbackList(callbacks)
