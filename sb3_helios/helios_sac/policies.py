"""HeliosSAC's policy: an actor initialised from the skill prior, SAC's critics, the frozen skill model.

The skill model (prior and decoder) is a frozen submodule of the policy, so its weights travel in
``policy.pth`` and a saved HeliosSAC zip needs no other file. Its architecture (and DPM) is
rebuilt from ``skill_model_spec`` (plain data, kept in ``policy_kwargs``).

KL convention: the policy's pre-tanh Gaussian N(mu, sigma) and the prior p(z|s) are compared
as distributions over the same variable (SAC's pre-tanh u, which the skill wrapper decodes as
z = u by default); D = KL(pi || p) is **summed over the latent dimensions** (the KL of the joint
diagonal Gaussians), so ``target_divergence`` is in nats per skill, not per dimension.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_helios.common.errors import HeliosError
from sb3_helios.skills.networks import SkillPrior
from sb3_helios.skills.skill_model import SkillModel, gaussian_kl

#: The reference critic: 6 hidden layers of 256.
DEFAULT_CRITIC_ARCH: list[int] = [256] * 6
_LOG_2PI = math.log(2.0 * math.pi)


class LeakyReLU02(nn.LeakyReLU):
    """LeakyReLU with the reference's slope 0.2 (SB3 builds ``activation_fn()`` without arguments), in place.

    In place is safe in SB3's MLPs (each follows a Linear whose output nothing else reads; its
    backward uses the result) and saves a tensor per layer: ~15 % of a 6 x 256 critic's
    forward-backward on one core (``bench/profile_steps.py``). The numbers are the same.
    """

    def __init__(self, negative_slope: float = 0.2, inplace: bool = True) -> None:
        super().__init__(negative_slope, inplace)


def analytic_kl(mean: th.Tensor, log_std: th.Tensor, prior_mean: th.Tensor, prior_log_std: th.Tensor) -> th.Tensor:
    """KL(N(mean, std) || N(prior_mean, prior_std)) of diagonal Gaussians, summed over the last dim."""
    return gaussian_kl(mean, log_std, prior_mean, prior_log_std).sum(dim=-1)


def _diag_log_prob(u: th.Tensor, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
    return (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * _LOG_2PI).sum(dim=-1)


def monte_carlo_kl(
    mean: th.Tensor,
    log_std: th.Tensor,
    prior_mean: th.Tensor,
    prior_log_std: th.Tensor,
    n_samples: int = 10,
) -> th.Tensor:
    """Monte-Carlo estimate of the KL of :func:`analytic_kl` from ``n_samples`` reparametrised draws.

    It estimates E[log pi(a) - log p(a)] over squashed actions a = b tanh(u), u ~ pi. Both
    densities of a carry the same change-of-variables term -log|da/du|, which cancels in the
    difference, so the estimate is computed on u and is unbiased for the analytic value.
    """
    noise = th.randn((n_samples, *mean.shape), device=mean.device, dtype=mean.dtype)
    u = mean + log_std.exp() * noise
    return (_diag_log_prob(u, mean, log_std) - _diag_log_prob(u, prior_mean, prior_log_std)).mean(dim=0)


def critic_net_arch(net_arch: list[int] | dict[str, list[int]] | None, actor_source: str) -> list[int]:
    """The critic's hidden layers from SAC-style ``net_arch``; refuses ``pi``, which a prior copy fixes.

    :param actor_source: what the actor copies, for the message (e.g. ``"the skill prior"``).
    """
    if net_arch is None:
        return list(DEFAULT_CRITIC_ARCH)
    if isinstance(net_arch, dict):
        if net_arch.get("pi"):
            raise HeliosError(
                f"net_arch['pi'] cannot be set: the actor copies {actor_source}'s architecture; set only net_arch['qf']"
            )
        return list(net_arch.get("qf", DEFAULT_CRITIC_ARCH))
    return list(net_arch)


#: The SACPolicy arguments a prior-regularised policy passes on unchanged.
_SAC_POLICY_ARGS = (
    "activation_fn",
    "log_std_init",
    "use_expln",
    "clip_mean",
    "features_extractor_class",
    "features_extractor_kwargs",
    "normalize_images",
    "optimizer_class",
    "optimizer_kwargs",
    "n_critics",
    "share_features_extractor",
)


def sac_policy_kwargs(arguments: dict[str, Any]) -> dict[str, Any]:
    """The SACPolicy arguments among a policy constructor's ``locals()``, for :class:`PriorRegularizedSACPolicy`."""
    return {name: arguments[name] for name in _SAC_POLICY_ARGS}


#: Optimisers with a fused (single-kernel, CPU and CUDA) implementation of the same update.
_FUSED_OPTIMIZERS = (th.optim.Adam, th.optim.AdamW)


def fast_optimizer_kwargs(
    optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any] | None
) -> dict[str, Any] | None:
    """``optimizer_kwargs`` with ``fused=True`` for Adam / AdamW unless ``fused`` or ``foreach`` is set.

    The fused update is the same algorithm in one kernel (float-rounding differences only). In a
    profile of HeliosSAC updates on one CPU core (6 x 256 twin critics) torch's default for-loop
    Adam took 1.44 ms per ``step`` call, the fused one 0.67 ms; on CUDA it also saves the launches.
    """
    if not (isinstance(optimizer_class, type) and issubclass(optimizer_class, _FUSED_OPTIMIZERS)):
        return optimizer_kwargs
    given = dict(optimizer_kwargs or {})
    if "fused" not in given and "foreach" not in given:
        given["fused"] = True
    return given


def _keep_batch_norm_eval(module: nn.Module) -> None:
    # BatchNorm statistics come from Phase I; batch statistics of replay data would shift them.
    for sub in module.modules():
        if isinstance(sub, nn.modules.batchnorm._BatchNorm):
            sub.eval()


class SkillPriorActor(Actor):
    """SAC actor whose Gaussian head is a copy of the skill-prior network (incl. its ObsNormalizer).

    Same tanh squashing and Box rescaling as SB3's :class:`Actor`; its BatchNorm layers stay in
    eval mode while training.

    :param prior_net: the network producing (mu, log_std); it reads the raw flat observation.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        prior_net: SkillPrior,
        features_extractor: nn.Module,
        features_dim: int,
        normalize_images: bool = True,
    ) -> None:
        # Actor.__init__ would build SB3's MLP head; the prior copy replaces it.
        BasePolicy.__init__(
            self,
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.use_sde = False
        self.sde_features_extractor = None
        self.net_arch: list[int] = []
        self.features_dim = features_dim
        self.activation_fn = nn.LeakyReLU
        self.log_std_init = 0.0
        self.use_expln = False
        self.full_std = True
        self.clip_mean = 0.0
        self.prior_net = prior_net
        # From the start: a forward pass in train mode would already move the running statistics.
        _keep_batch_norm_eval(self.prior_net)
        self.action_dist = SquashedDiagGaussianDistribution(int(action_space.shape[0]))  # type: ignore[assignment]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = BasePolicy._get_constructor_parameters(self)
        data.update(prior_net=self.prior_net, features_extractor=self.features_extractor, features_dim=self.features_dim)
        return data

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        features = self.extract_features(obs, self.features_extractor)
        mean, log_std = self.prior_net(features)
        return mean, log_std, {}

    def train(self, mode: bool = True) -> SkillPriorActor:
        super().train(mode)
        _keep_batch_norm_eval(self)
        return self


class PriorRegularizedSACPolicy(SACPolicy):
    """SAC policy regularised towards a frozen prior: prior-initialised actor, SAC critics, the frozen prior.

    The prior is a frozen submodule (attribute :attr:`prior_attr`), so its weights travel in
    ``policy.pth``; its architecture is rebuilt from a spec (plain data, kept in ``policy_kwargs``
    under :attr:`spec_name`). The optimisers cover the actor and the critic only; the prior never
    trains and stays in eval mode. Subclasses say how to build the prior from its spec
    (:meth:`_build_prior`) and which of its networks the actor copies (:meth:`_prior_network`).

    :param prior_spec: the prior's spec (stored as ``self.<spec_name>``).
    :param init_actor_from_prior: start the actor as an exact copy of the prior network; else only
        its observation normaliser is copied and its weights are freshly initialised.
    :param net_arch: the critic's hidden layers (a list, or ``dict(qf=[...])``); default 6 x 256.
        The actor's architecture is the prior's and cannot be set.
    :param sac_kwargs: the other :class:`SACPolicy` arguments. Adam / AdamW default to their fused
        implementation (:func:`fast_optimizer_kwargs`); ``optimizer_kwargs=dict(fused=False)`` (or
        any ``foreach``) restores torch's choice.
    """

    actor: SkillPriorActor
    #: The keyword argument (and attribute) that holds the prior's spec.
    spec_name: ClassVar[str]
    #: The attribute that holds the frozen prior (its state_dict prefix in ``policy.pth``).
    prior_attr: ClassVar[str]
    #: What the actor copies, for messages (e.g. ``"the skill prior"``).
    actor_source: ClassVar[str]
    #: The messages for a missing spec and for use_sde=True.
    missing_spec_message: ClassVar[str]
    sde_message: ClassVar[str]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        prior_spec: dict[str, Any] | None,
        init_actor_from_prior: bool,
        net_arch: list[int] | dict[str, list[int]] | None,
        use_sde: bool,
        **sac_kwargs: Any,
    ) -> None:
        if prior_spec is None:
            raise HeliosError(self.missing_spec_message)
        if use_sde:
            raise HeliosError(self.sde_message)
        critic_arch = critic_net_arch(net_arch, self.actor_source)
        sac_kwargs["optimizer_kwargs"] = fast_optimizer_kwargs(
            sac_kwargs.get("optimizer_class", th.optim.Adam), sac_kwargs.get("optimizer_kwargs")
        )
        # Plain attributes, read by _build() which SACPolicy.__init__ calls.
        setattr(self, self.spec_name, prior_spec)
        self.init_actor_from_prior = bool(init_actor_from_prior)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=dict(pi=[], qf=critic_arch),
            use_sde=use_sde,
            **sac_kwargs,
        )

    @property
    def frozen_prior(self) -> nn.Module:
        """The frozen prior submodule (``self.<prior_attr>``)."""
        return getattr(self, self.prior_attr)

    @abstractmethod
    def _build_prior(self, spec: dict[str, Any]) -> nn.Module:
        """The prior of ``spec`` (weights freshly initialised), after checking the spaces fit it."""

    @abstractmethod
    def _make_actor_network(self) -> SkillPrior:
        """A fresh network of the architecture of the prior network the actor copies."""

    @abstractmethod
    def _prior_network(self, prior: nn.Module) -> SkillPrior:
        """The network of ``prior`` whose weights (or observation normaliser) the actor copies."""

    def _build(self, lr_schedule: Schedule) -> None:
        prior = self._build_prior(getattr(self, self.spec_name))
        # Frozen before _build creates the optimisers (which only see actor and critic anyway).
        prior.requires_grad_(False)
        setattr(self, self.prior_attr, prior.eval())
        super()._build(lr_schedule)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> SkillPriorActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        if actor_kwargs["features_dim"] != self.frozen_prior.obs_dim:
            raise HeliosError(
                f"the actor is a copy of {self.actor_source}, which reads the raw flat observation; "
                "keep the default features extractor (FlattenExtractor)"
            )
        return SkillPriorActor(
            self.observation_space,
            self.action_space,
            self._make_actor_network(),
            actor_kwargs["features_extractor"],
            actor_kwargs["features_dim"],
            normalize_images=self.normalize_images,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update({self.spec_name: getattr(self, self.spec_name), "init_actor_from_prior": self.init_actor_from_prior})
        return data

    @th.no_grad()
    def load_prior(self, prior: nn.Module) -> None:
        """Copy ``prior``'s weights into the frozen submodule and (re)initialise the actor from its network."""
        self.frozen_prior.load_state_dict(prior.state_dict())
        network = self._prior_network(self.frozen_prior)
        if self.init_actor_from_prior:
            self.actor.prior_net.load_state_dict(network.state_dict())
        else:
            self.actor.prior_net.obs_norm.load_state_dict(network.obs_norm.state_dict())

    @th.no_grad()
    def prior_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(mu, log_std) of the frozen prior p(. | obs), over the actor's pre-tanh variable."""
        return self.frozen_prior.prior_params(obs)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.frozen_prior.eval()

    def train(self, mode: bool = True) -> PriorRegularizedSACPolicy:
        super().train(mode)
        self.frozen_prior.eval()
        _keep_batch_norm_eval(self.actor)
        return self


class HeliosSACPolicy(PriorRegularizedSACPolicy):
    """SAC policy for skill space: prior-initialised actor, SAC critics, frozen skill model.

    The optimisers cover the actor and the critic only; ``skill_model`` (prior, decoder,
    encoder) never trains and stays in eval mode.

    :param skill_model_spec: :meth:`SkillModel.to_spec` of the skill model (architecture + DPM);
        HeliosSAC fills it in. Weights are copied in by :meth:`load_skill_model` or from ``policy.pth``.
    :param init_actor_from_prior: start the actor as an exact copy of the prior network; else only
        its observation normaliser is copied and its weights are freshly initialised.
    :param net_arch: the critic's hidden layers (a list, or ``dict(qf=[...])``); default 6 x 256.
        The actor's architecture is the prior's and cannot be set.
    :param activation_fn: the critic's activation; default LeakyReLU(0.2).
    """

    spec_name = "skill_model_spec"
    prior_attr = "skill_model"
    actor_source = "the skill prior"
    missing_spec_message = "HeliosSACPolicy needs skill_model_spec (HeliosSAC sets it from skill_model=...)"
    sde_message = "HeliosSAC does not support gSDE (use_sde=True): its actor is the skill prior's Gaussian"
    skill_model: SkillModel

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        skill_model_spec: dict[str, Any] | None = None,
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
            skill_model_spec,
            init_actor_from_prior,
            net_arch,
            use_sde,
            **sac_policy_kwargs(locals()),
        )

    def _build_prior(self, spec: dict[str, Any]) -> SkillModel:
        skill_model = SkillModel.from_spec(spec)
        obs_space, act_space = self.observation_space, self.action_space
        if not isinstance(obs_space, spaces.Box) or obs_space.shape != (skill_model.obs_dim,):
            raise HeliosError(
                f"the observation space {obs_space} does not match the skill model's {skill_model.obs_dim}-D "
                "observations; wrap the env with SkillActionWrapper"
            )
        if not isinstance(act_space, spaces.Box) or act_space.shape != (skill_model.latent_dim,):
            raise HeliosError(
                f"the action space {act_space} is not the skill model's {skill_model.latent_dim}-D latent box; "
                "wrap the env with SkillActionWrapper"
            )
        return skill_model

    def _make_actor_network(self) -> SkillPrior:
        return self.skill_model.new_prior_network()

    def _prior_network(self, prior: nn.Module) -> SkillPrior:
        return prior.prior  # type: ignore[return-value]

    def load_skill_model(self, skill_model: SkillModel) -> None:
        """Copy ``skill_model``'s weights into the frozen submodule and (re)initialise the actor from its prior."""
        self.load_prior(skill_model)


MlpPolicy = HeliosSACPolicy
