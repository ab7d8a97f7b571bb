"""The skill-model artifact: encoder, decoder, prior and DPM in one validated file.

Phase II needs only this object: :meth:`SkillModel.decode` runs the frozen decoder,
:meth:`SkillModel.prior_params` gives p(z | s), and :attr:`SkillModel.dpm` the skill clusters.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import load_artifact, save_artifact
from sb3_helios.skills.networks import ENCODER_CELLS, SkillDecoder, SkillEncoder, SkillPrior

ARTIFACT_FORMAT = "sb3-helios-skill-model"
FORMAT_VERSION = 1


@dataclass
class SkillNetConfig:
    """Architecture of the three networks (reference values as defaults)."""

    latent_dim: int = 10
    horizon: int = 10
    hidden_size: int = 128
    encoder_cell: str = "gru"
    encoder_uses_states: bool = True
    decoder_layers: int = 5
    prior_layers: int = 6
    batch_norm: bool = True
    squash_actions: bool = True
    log_std_bounds: tuple[float, float] = (-10.0, 2.0)
    #: observation entries the three networks see: None (all), a list of indices, or the name of a domain's
    #: subset (:attr:`sb3_helios.domains.DomainSpec.obs_feature_sets`, e.g. ``kitchen_positions``).
    obs_features: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        least = {"latent_dim": 1, "horizon": 1, "hidden_size": 1, "decoder_layers": 0, "prior_layers": 0}
        for name, low in least.items():
            if getattr(self, name) < low:
                raise HeliosError(f"net.{name} must be at least {low}, not {getattr(self, name)}")
        if self.encoder_cell not in ENCODER_CELLS:
            raise HeliosError(f"net.encoder_cell must be one of {', '.join(ENCODER_CELLS)}, not {self.encoder_cell!r}")
        low, high = self.log_std_bounds
        if not low < high:
            raise HeliosError(f"net.log_std_bounds must be [low, high] with low < high, not {list(self.log_std_bounds)}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "SkillNetConfig":
        """Build from a config mapping, refusing unknown keys by name."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise HeliosError(f"unknown network config key(s) {unknown}; known keys: {sorted(known)}")
        values = dict(values)
        if "log_std_bounds" in values:
            values["log_std_bounds"] = tuple(float(v) for v in values["log_std_bounds"])
        if values.get("obs_features") is not None:
            values["obs_features"] = resolve_obs_features(values["obs_features"])
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["log_std_bounds"] = list(self.log_std_bounds)
        out["obs_features"] = None if self.obs_features is None else list(self.obs_features)
        return out


def resolve_obs_features(value: str | Sequence[int]) -> tuple[int, ...]:
    """Indices of ``net.obs_features``: a domain's named subset (:func:`sb3_helios.domains.obs_feature_sets`) or a list of ints."""
    if isinstance(value, str):
        from sb3_helios.domains import obs_feature_sets  # the registry names them; imported on use

        named = obs_feature_sets()
        if value not in named:
            raise HeliosError(
                f"unknown net.obs_features {value!r}; use null (all), a list of indices or one of: {', '.join(named)}"
            )
        return named[value]
    try:
        indices = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise HeliosError(f"net.obs_features must be null, a list of indices or a name, not {value!r}") from None
    if not indices or min(indices) < 0 or len(set(indices)) != len(indices):
        raise HeliosError(f"net.obs_features must be distinct indices >= 0, got {list(indices)}")
    return indices


class SkillModel(nn.Module):
    """Encoder q(z|s,a), closed-loop decoder p(a|z,s), prior p(z|s_0) and a DPM over z.

    :param obs_dim: size of the flat observation vector.
    :param action_dim: size of the action vector (actions in [-1, 1]).
    :param net_config: architecture; see :class:`SkillNetConfig`.
    :param dpm: the fitted :class:`~sb3_helios.skills.dpm.DirichletProcessMixture`, or None
        for a single-Gaussian (SPIRL) model.
    :param metadata: free-form facts (dataset, epochs, training config) kept in the artifact.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        net_config: SkillNetConfig | None = None,
        dpm: Any | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        cfg = net_config or SkillNetConfig()
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.net_config = cfg
        self.dpm = dpm
        self.metadata: dict[str, Any] = dict(metadata or {})
        if cfg.obs_features is not None and max(cfg.obs_features) >= obs_dim:
            raise HeliosError(
                f"net.obs_features selects index {max(cfg.obs_features)} but observations have {obs_dim} entries; "
                "fix the list or use null (all)"
            )
        self.encoder = SkillEncoder(
            obs_dim,
            action_dim,
            cfg.latent_dim,
            cfg.hidden_size,
            cfg.encoder_cell,
            cfg.encoder_uses_states,
            cfg.log_std_bounds,
            cfg.obs_features,
        )
        self.decoder = SkillDecoder(
            obs_dim,
            action_dim,
            cfg.latent_dim,
            cfg.hidden_size,
            cfg.decoder_layers,
            cfg.batch_norm,
            cfg.squash_actions,
            cfg.obs_features,
        )
        self.prior = self.new_prior_network()

    def new_prior_network(self) -> SkillPrior:
        """A freshly initialised network of the prior's architecture (the prior, and Phase II's actor, which copies it)."""
        cfg = self.net_config
        return SkillPrior(
            self.obs_dim,
            cfg.latent_dim,
            cfg.hidden_size,
            cfg.prior_layers,
            cfg.batch_norm,
            cfg.log_std_bounds,
            cfg.obs_features,
        )

    # ----------------------------------------------------------------- dimensions
    @property
    def latent_dim(self) -> int:
        return self.net_config.latent_dim

    @property
    def horizon(self) -> int:
        """L: the number of actions one skill runs for."""
        return self.net_config.horizon

    @property
    def n_components(self) -> int:
        """Number of DPM components (1 for a single-Gaussian model)."""
        return 1 if self.dpm is None else int(self.dpm.n_components_)

    # ----------------------------------------------------------------- networks
    def set_obs_normalization(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Normalise observations with these statistics in all three networks."""
        mean = torch.as_tensor(np.asarray(mean), dtype=torch.float32)
        std = torch.as_tensor(np.asarray(std), dtype=torch.float32)
        for net in (self.encoder, self.decoder, self.prior):
            net.obs_norm.set(mean, std)

    def encode(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, log_std) of q(z | window); states (B, L+1, S), actions (B, L, A)."""
        return self.encoder(states, actions)

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Decoder actions for ``obs`` (N, S) under skills ``z`` (N, nz)."""
        return self.decoder(obs, z)

    def reconstruct(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Closed-loop reconstruction of a window: decode z on each of the first L states.

        ``z`` (B, nz) is broadcast over the window's steps (projected once per window).
        """
        return self.decoder(states[:, : self.horizon], z.unsqueeze(1))

    def prior_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, log_std) of the skill prior p(z | obs)."""
        return self.prior(obs)

    @torch.no_grad()
    def act(self, obs: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Run the frozen decoder on numpy inputs (one or a batch); returns float64 actions."""
        was_training = self.training
        if was_training:  # switching modes walks every submodule: skip it on the hot path
            self.eval()
        device = self.encoder.head.weight.device
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=device)
        z_t = torch.as_tensor(np.asarray(z, dtype=np.float32), device=device)
        single = obs_t.ndim == 1
        if single:
            obs_t, z_t = obs_t[None], z_t[None]
        action = self.decoder(obs_t, z_t).cpu().numpy().astype(np.float64)
        if was_training:
            self.train()
        return action[0] if single else action

    # ----------------------------------------------------------------- serialisation
    def to_spec(self) -> dict[str, Any]:
        """Everything but the weights (dims, architecture, DPM state, metadata), as plain data."""
        return {
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "net_config": self.net_config.to_dict(),
            "dpm": None if self.dpm is None else self.dpm.get_state(),
            "metadata": copy.deepcopy(self.metadata),
        }

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> "SkillModel":
        """A model with the architecture and DPM of ``spec``; weights are freshly initialised."""
        dpm = None
        if spec.get("dpm") is not None:
            from sb3_helios.skills.dpm import DirichletProcessMixture

            dpm = DirichletProcessMixture.from_state(spec["dpm"])
        return cls(
            spec["obs_dim"],
            spec["action_dim"],
            SkillNetConfig.from_dict(spec["net_config"]),
            dpm=dpm,
            metadata=spec.get("metadata"),
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write the artifact atomically (temp file, then rename); returns the path."""
        return save_artifact(path, ARTIFACT_FORMAT, FORMAT_VERSION, self.to_spec(), self)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> "SkillModel":
        """Load and validate an artifact written by :meth:`save` (or a shipped prior's name); returns it in eval mode."""
        from sb3_helios.priors import resolve_prior, shipped_names

        path = resolve_prior(path)
        payload = load_artifact(
            path,
            ARTIFACT_FORMAT,
            FORMAT_VERSION,
            "skill model",
            f"pass the skill_model.pt written by `helios-sb3 pretrain`, or a shipped prior: {shipped_names()}",
            damaged_hint="re-run `helios-sb3 pretrain` to write it again (or use a copy of skill_model.pt)",
        )
        try:
            model = cls.from_spec(payload["spec"])
            model.load_state_dict(payload["state_dict"])
        except (KeyError, RuntimeError, TypeError) as exc:
            raise HeliosError(f"{str(Path(path))!r} is a damaged skill model: {exc}") from None
        return model.to(device).eval()


def gaussian_kl(mu_q: torch.Tensor, log_std_q: torch.Tensor, mu_p: torch.Tensor, log_std_p: torch.Tensor) -> torch.Tensor:
    """Elementwise KL(N(mu_q, std_q^2) || N(mu_p, std_p^2)) of diagonal Gaussians (sum it yourself)."""
    var_q = torch.exp(2 * log_std_q)
    var_p = torch.exp(2 * log_std_p)
    return log_std_p - log_std_q + (var_q + (mu_q - mu_p) ** 2) / (2 * var_p) - 0.5
