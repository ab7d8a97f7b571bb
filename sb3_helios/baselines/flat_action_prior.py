"""Phase I of the flat-prior baseline: the single-step action prior p(a | s) and its fit to play data.

:class:`FlatActionPrior` is a diagonal Gaussian over the pre-tanh action
``u = atanh(clip(a, -1 + eps, 1 - eps))``, from an MLP on the state (the skill prior's network,
:class:`~sb3_helios.skills.networks.SkillPrior`, with its ObsNormalizer), with its artifact
(``flat_prior.pt``: format header, spec and weights as plain data). :func:`fit_flat_prior` fits it
by maximum likelihood to (s, a) pairs, :func:`pretrain_flat_prior` to the pairs of a Minari
dataset. Phase II, SAC regularised towards the prior, is :mod:`sb3_helios.baselines.flat_prior`.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import load_artifact, save_artifact
from sb3_helios.skills.networks import SkillPrior
from sb3_helios.skills.skill_model import ARTIFACT_FORMAT as SKILL_MODEL_FORMAT

ARTIFACT_FORMAT = "sb3-helios-flat-action-prior"
FORMAT_VERSION = 1
#: Data actions are clipped to [-1 + eps, 1 - eps] before atanh: saturated actions (|a| = 1,
#: common in scripted play data) map to |u| = atanh(0.999) ~ 3.8 instead of infinity.
ACTION_EPS = 1e-3
PRIOR_NAME = "flat_prior.pt"
_LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------- the prior
class FlatActionPrior(nn.Module):
    """p(a | s): a diagonal Gaussian over the pre-tanh action u = atanh(a), from an MLP on the state.

    :param obs_dim: size of the flat observation vector.
    :param action_dim: size of the action vector (actions in [-1, 1]).
    :param hidden_size: width of the hidden layers (reference: 128).
    :param n_hidden: number of hidden layers (reference: 6, as the skill prior).
    :param batch_norm: BatchNorm after each hidden Linear (then LeakyReLU(0.2)).
    :param log_std_bounds: clamp of the predicted log standard deviation.
    :param action_eps: data actions are clipped to ``[-1 + eps, 1 - eps]`` before atanh.
    :param metadata: free-form facts (dataset, training config, metrics) kept in the artifact.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_size: int = 128,
        n_hidden: int = 6,
        batch_norm: bool = True,
        log_std_bounds: tuple[float, float] = (-10.0, 2.0),
        action_eps: float = ACTION_EPS,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 < float(action_eps) < 1.0:
            raise HeliosError(f"action_eps must be in (0, 1), not {action_eps}")
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.hidden_size = int(hidden_size)
        self.n_hidden = int(n_hidden)
        self.batch_norm = bool(batch_norm)
        self.log_std_bounds = (float(log_std_bounds[0]), float(log_std_bounds[1]))
        self.action_eps = float(action_eps)
        self.metadata: dict[str, Any] = dict(metadata or {})
        # The skill prior's network with the action as its "latent": same MLP, same normaliser.
        self.net = self.make_network()

    def make_network(self) -> SkillPrior:
        """A fresh network of this prior's architecture (the RL actor is one, with the prior's weights)."""
        return SkillPrior(self.obs_dim, self.action_dim, self.hidden_size, self.n_hidden, self.batch_norm,
                          self.log_std_bounds)  # fmt: skip

    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(mu, log_std) of the Gaussian over u for ``obs`` (N, obs_dim)."""
        return self.net(obs)

    def prior_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(mu, log_std) of p(u | obs); the same call as :meth:`SkillModel.prior_params`."""
        return self.net(obs)

    def set_obs_normalization(self, mean: np.ndarray | th.Tensor, std: np.ndarray | th.Tensor) -> None:
        """Normalise observations with these statistics from now on."""
        self.net.obs_norm.set(th.as_tensor(np.asarray(mean), dtype=th.float32),
                              th.as_tensor(np.asarray(std), dtype=th.float32))  # fmt: skip

    def pre_tanh(self, actions: th.Tensor) -> th.Tensor:
        """u = atanh(clip(a, -1 + eps, 1 - eps)): the variable the Gaussian is over."""
        bound = 1.0 - self.action_eps
        return th.atanh(actions.clamp(-bound, bound))

    def log_prob(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log p(u | s) of the data actions' pre-tanh values, summed over action dims (one per sample).

        It is the density of u; the density of a differs by -sum log(1 - a**2), which does not
        depend on the network, so both give the same maximum-likelihood fit.
        """
        mean, log_std = self.net(obs)
        u = self.pre_tanh(actions)
        return (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * _LOG_2PI).sum(dim=-1)

    def nll(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Mean negative log-likelihood of a batch (nats per transition): the training loss."""
        return -self.log_prob(obs, actions).mean()

    @th.no_grad()
    def sample(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Actions a = tanh(u), u ~ p(u | obs) (or its mean)."""
        mean, log_std = self.net(obs)
        u = mean if deterministic else mean + log_std.exp() * th.randn_like(mean)
        return th.tanh(u)

    # ----------------------------------------------------------------- serialisation
    def to_spec(self) -> dict[str, Any]:
        """Everything but the weights, as plain data (kept in a FlatPriorSAC's policy_kwargs)."""
        return {
            "format": ARTIFACT_FORMAT,
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "hidden_size": self.hidden_size,
            "n_hidden": self.n_hidden,
            "batch_norm": self.batch_norm,
            "log_std_bounds": list(self.log_std_bounds),
            "action_eps": self.action_eps,
            "metadata": dict(self.metadata),
        }

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> FlatActionPrior:
        """A prior with the architecture of ``spec``; weights freshly initialised."""
        if not isinstance(spec, dict) or spec.get("format") != ARTIFACT_FORMAT:
            raise HeliosError("the flat-prior spec is not one written by FlatActionPrior.to_spec()")
        return cls(
            spec["obs_dim"], spec["action_dim"], spec["hidden_size"], spec["n_hidden"], spec["batch_norm"],
            tuple(spec["log_std_bounds"]), spec["action_eps"], spec.get("metadata"),
        )  # fmt: skip

    def save(self, path: str | os.PathLike) -> Path:
        """Write the artifact atomically (temp file, then rename); returns the path."""
        return save_artifact(path, ARTIFACT_FORMAT, FORMAT_VERSION, self.to_spec(), self)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | th.device = "cpu") -> FlatActionPrior:
        """Load and validate an artifact written by :meth:`save`; returns it in eval mode."""
        from sb3_helios.methods import PRIORS, method_names

        config = next((spec.config for spec in PRIORS.values() if spec.kind == "flat"), "<flat prior config>")
        skill_methods = "/".join(method_names("skill"))
        payload = load_artifact(
            path,
            ARTIFACT_FORMAT,
            FORMAT_VERSION,
            "flat prior",
            f"pass the {PRIOR_NAME} written by pretrain_flat_prior",
            title="flat action prior",
            foreign_hints={SKILL_MODEL_FORMAT: f" (it is a skill model: use it with --algo {skill_methods})"},
            damaged_hint=f"re-run `helios-sb3 pretrain --config {config}` to write it again (or use a copy of {PRIOR_NAME})",
        )
        try:
            prior = cls.from_spec(payload["spec"])
            prior.load_state_dict(payload["state_dict"])
        except (KeyError, RuntimeError, TypeError, HeliosError) as exc:
            raise HeliosError(f"{str(Path(path))!r} is a damaged flat prior: {exc}") from None
        return prior.to(device).eval()


def as_flat_prior(prior: FlatActionPrior | str | os.PathLike) -> FlatActionPrior:
    """``prior`` itself, or the artifact at that path."""
    if isinstance(prior, FlatActionPrior):
        return prior
    if not isinstance(prior, (str, os.PathLike)):
        raise HeliosError(f"prior must be a FlatActionPrior or the path of {PRIOR_NAME}, not {type(prior).__name__}")
    return FlatActionPrior.load(prior)


# --------------------------------------------------------------------------- Phase I: fitting
def fit_flat_prior(
    prior: FlatActionPrior,
    observations: np.ndarray,
    actions: np.ndarray,
    epochs: int = 100,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
    steps_per_epoch: int | None = None,
    weight_decay: float = 0.0,
    grad_clip_norm: float | None = None,
    val_observations: np.ndarray | None = None,
    val_actions: np.ndarray | None = None,
    device: str | th.device = "cpu",
) -> list[dict[str, float]]:
    """Maximum-likelihood fit of ``prior`` to (s, a) pairs with RAdam (the Phase I optimiser); returns per-epoch metrics.

    Batches are drawn uniformly from the pairs by a seeded generator. The prior is left in eval mode.

    :param steps_per_epoch: gradient steps per epoch (None: ``len(pairs) // batch_size``, at least 1).
    :param val_observations: held-out pairs whose NLL is reported as ``val_nll`` after each epoch.
    """
    obs_t, act_t = _pairs_to_tensors(observations, actions, prior.obs_dim, prior.action_dim, "training")
    val = None
    if val_observations is not None and val_actions is not None and len(val_observations):
        val = _pairs_to_tensors(val_observations, val_actions, prior.obs_dim, prior.action_dim, "validation")
    if int(epochs) < 1 or int(batch_size) < 1:
        raise HeliosError(f"epochs and batch_size must be >= 1 (got {epochs}, {batch_size})")
    if not float(lr) > 0.0:
        raise HeliosError(f"the learning rate must be > 0, not {lr}")
    dev = th.device(device)
    prior.to(dev)
    n = len(obs_t)
    steps = int(steps_per_epoch or max(1, n // int(batch_size)))
    gen = th.Generator().manual_seed(int(seed))
    # BatchNorm needs two samples per batch in training mode.
    batch = min(int(batch_size), n) if n > 1 else 1
    if batch < 2 and prior.batch_norm:
        raise HeliosError("the flat prior has BatchNorm layers and needs at least 2 training pairs")
    optimizer = th.optim.RAdam(prior.parameters(), lr=float(lr), weight_decay=float(weight_decay))
    history: list[dict[str, float]] = []
    for epoch in range(int(epochs)):
        t0 = time.perf_counter()
        prior.train()
        total = 0.0
        for step in range(steps):
            idx = th.randint(n, (batch,), generator=gen)
            loss = prior.nll(obs_t[idx].to(dev), act_t[idx].to(dev))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip_norm is not None:
                nn.utils.clip_grad_norm_(prior.parameters(), float(grad_clip_norm))
            optimizer.step()
            value = float(loss.detach())
            if not math.isfinite(value):
                raise HeliosError(
                    f"the flat-prior NLL became non-finite at epoch {epoch}, step {step}; lower the learning rate "
                    "or set a gradient clip norm"
                )
            total += value
        row = {"epoch": epoch, "nll": total / steps, "val_nll": math.nan}
        prior.eval()
        if val is not None:
            row["val_nll"] = evaluate_nll(prior, *val)
        row["time_s"] = round(time.perf_counter() - t0, 3)
        history.append(row)
    prior.eval()
    return history


@th.no_grad()
def evaluate_nll(prior: FlatActionPrior, observations: Any, actions: Any, chunk: int = 8192) -> float:
    """Mean NLL (nats per transition) of (s, a) pairs under ``prior`` in eval mode."""
    obs_t, act_t = _pairs_to_tensors(observations, actions, prior.obs_dim, prior.action_dim, "evaluation")
    was_training = prior.training
    prior.eval()
    dev = next(prior.parameters()).device
    total = 0.0
    for i in range(0, len(obs_t), chunk):
        total += float(-prior.log_prob(obs_t[i : i + chunk].to(dev), act_t[i : i + chunk].to(dev)).sum())
    prior.train(was_training)
    return total / len(obs_t)


def _pairs_to_tensors(
    observations: Any, actions: Any, obs_dim: int, action_dim: int, what: str
) -> tuple[th.Tensor, th.Tensor]:
    """Validated float32 tensors (N, obs_dim), (N, action_dim) of (s, a) pairs with actions in [-1, 1]."""
    obs = np.asarray(observations.cpu() if isinstance(observations, th.Tensor) else observations, dtype=np.float32)
    act = np.asarray(actions.cpu() if isinstance(actions, th.Tensor) else actions, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise HeliosError(f"{what} observations have shape {obs.shape}; expected (N, {obs_dim})")
    if act.ndim != 2 or act.shape[1] != action_dim:
        raise HeliosError(f"{what} actions have shape {act.shape}; expected (N, {action_dim})")
    if len(obs) != len(act) or len(obs) == 0:
        raise HeliosError(f"{what} data has {len(obs)} observations for {len(act)} actions; expected as many, at least one")
    if not (np.isfinite(obs).all() and np.isfinite(act).all()):
        raise HeliosError(f"{what} data has NaN/inf values; clean or regenerate the dataset")
    peak = float(np.abs(act).max())
    if peak > 1.0 + 1e-5:
        raise HeliosError(
            f"{what} actions reach {peak:.3g} in magnitude; the flat prior models tanh-squashed actions in [-1, 1]: "
            "rescale them to the [-1, 1] box"
        )
    return th.from_numpy(obs), th.from_numpy(act)


def episode_pairs(episodes: Any) -> tuple[np.ndarray, np.ndarray]:
    """All (s_t, a_t) pairs of :class:`~sb3_helios.data.minari_data.Episodes` (the final states have no action)."""
    obs = np.concatenate([o[:-1] for o in episodes.observations], axis=0)
    act = np.concatenate(episodes.actions, axis=0)
    return obs, act


def default_flat_config(dataset: Any) -> str | None:
    """The packaged flat-prior config of ``dataset``'s domain (:attr:`~sb3_helios.domains.DomainSpec.prior_configs`);
    None, the generic defaults (dims from the data), for data of no registered domain or one without such a config."""
    from sb3_helios.domains import dataset_domain
    from sb3_helios.methods import PRIORS

    domain = dataset_domain(dataset)
    prior = next((name for name, spec in PRIORS.items() if spec.kind == "flat"), None)
    if domain is None or prior is None or prior not in domain.prior_configs:
        return None
    return domain.prior_config(prior)


def pretrain_flat_prior(
    dataset: Any,
    out_path: str | os.PathLike,
    config: Any = None,
    epochs: int | None = None,
    seed: int = 0,
    device: str | th.device = "cpu",
    force: bool = False,
    threads: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> FlatActionPrior:
    """Fit the flat action prior to a Minari dataset and write it atomically to ``out_path``.

    The config is a Phase I pretraining config (:func:`sb3_helios.skills.pretrain.load_config`;
    default: :func:`default_flat_config` of the dataset). Used: ``data`` (obs key, expected sizes, the split by
    episode, observation normalisation), ``net.hidden_size``, ``net.prior_layers``,
    ``net.batch_norm``, ``net.log_std_bounds`` and ``optim`` (RAdam lr, batch size, epochs, steps
    per epoch, weight decay, gradient clip); the skill-model keys (encoder, decoder, latent size,
    losses, DPM, plots) do not apply to a single-step action prior.

    :param out_path: the artifact file (an existing directory gets ``flat_prior.pt`` inside).
    :param epochs: overrides ``optim.epochs``.
    :param force: replace an existing artifact.
    :param threads: ``torch.set_num_threads`` for this process (None: leave as is).
    :param overrides: config sections merged on top (e.g. ``{"optim": {"epochs": 3}}``).
    """
    from sb3_helios.data.minari_data import load_episodes, split_episodes
    from sb3_helios.skills.pretrain import load_config

    cfg = load_config(default_flat_config(dataset) if config is None else config, overrides)
    out = Path(out_path)
    if out.is_dir():
        out = out / PRIOR_NAME
    if out.exists() and not force:
        raise HeliosError(f"{str(out)!r} already exists; pass force=True (--force) to replace it")
    if threads is not None:
        if int(threads) < 1:
            raise HeliosError(f"threads must be >= 1, not {threads}")
        th.set_num_threads(int(threads))
    if int(seed) < 0:
        raise HeliosError(f"seed must be >= 0, not {seed}")
    if epochs is not None:
        if int(epochs) < 1:
            raise HeliosError(f"epochs must be >= 1, not {epochs}")
        cfg.optim.epochs = int(epochs)
    try:
        dev = th.device(device)
    except (RuntimeError, TypeError):
        raise HeliosError(f"unknown device {device!r}; use cpu or cuda") from None
    if dev.type == "cuda" and not th.cuda.is_available():
        raise HeliosError("device cuda requested but no CUDA GPU is available; use --device cpu")

    episodes = load_episodes(dataset, cfg.data.obs_key, 1, cfg.data.obs_dim, cfg.data.action_dim)
    train_eps, val_eps = split_episodes(episodes, cfg.data.val_fraction, cfg.data.split_seed)
    obs, act = episode_pairs(train_eps)
    val_obs, val_act = episode_pairs(val_eps) if len(val_eps) else (None, None)

    th.manual_seed(int(seed))  # the network's initial weights
    net = cfg.net
    prior = FlatActionPrior(episodes.obs_dim, episodes.action_dim, net.hidden_size, net.prior_layers,
                            net.batch_norm, net.log_std_bounds)  # fmt: skip
    if cfg.data.normalize_obs:
        prior.set_obs_normalization(*train_eps.obs_stats())
    optim = cfg.optim
    history = fit_flat_prior(
        prior, obs, act, epochs=optim.epochs, batch_size=optim.batch_size, lr=optim.lr, seed=int(seed),
        steps_per_epoch=optim.steps_per_epoch, weight_decay=optim.weight_decay, grad_clip_norm=optim.grad_clip_norm,
        val_observations=val_obs, val_actions=val_act, device=dev,
    )  # fmt: skip
    prior.metadata.update(
        dataset_id=episodes.dataset_id, **episodes.sources, n_episodes=len(episodes), n_steps=episodes.n_steps,
        train_episodes=train_eps.episode_ids, val_episodes=val_eps.episode_ids, seed=int(seed),
        config={"data": vars(cfg.data).copy(), "optim": vars(optim).copy(),
                "net": {"hidden_size": net.hidden_size, "prior_layers": net.prior_layers,
                        "batch_norm": net.batch_norm, "log_std_bounds": list(net.log_std_bounds)}},
        metrics=history,
    )  # fmt: skip
    prior.cpu().save(out)
    return prior.eval()
