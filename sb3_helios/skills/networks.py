"""Phase I networks: recurrent skill encoder, closed-loop skill decoder, skill prior."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

#: The recurrent cells the skill encoder can use.
ENCODER_CELLS = ("gru", "lstm")


class ObsNormalizer(nn.Module):
    """Fixed affine map ``(obs - mean) / std`` with statistics of the pretraining data, then the
    selection of the observation features the network may see.

    Identity until :meth:`set` is called. Each network owns one, so a copy of the prior (the
    RL policy's initialisation) carries the normalisation and the selection with it.

    :param features: indices of the observation entries to keep (None: all). The kitchen skill
        networks see positions only: with joint velocities, which echo the previous action, a
        closed-loop decoder learns to copy its last action and drifts (docs/design.md).
    """

    def __init__(self, obs_dim: int, features: Sequence[int] | None = None) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        idx = None if features is None else torch.as_tensor(list(features), dtype=torch.long)
        if idx is not None and (
            idx.numel() == 0 or int(idx.min()) < 0 or int(idx.max()) >= obs_dim or idx.unique().numel() != idx.numel()
        ):
            raise ValueError(f"obs features must be distinct indices in [0, {obs_dim}), got {list(features)}")
        self.register_buffer("features", idx)  # None: every entry (and nothing in the state dict)

    @property
    def out_dim(self) -> int:
        """Size of the normalised, selected observation."""
        return self.mean.numel() if self.features is None else int(self.features.numel())

    def set(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Use ``mean`` and ``std`` (clamped away from zero) from now on."""
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(std, dtype=self.std.dtype).clamp_min(1e-3))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.features is None:
            return (obs - self.mean) / self.std
        # Select first, then normalise: the same values on only the entries kept.
        f = self.features
        return (obs.index_select(-1, f) - self.mean.index_select(0, f)) / self.std.index_select(0, f)


def mlp(
    in_dim: int,
    out_dim: int,
    hidden_size: int,
    n_hidden: int,
    batch_norm: bool,
    negative_slope: float = 0.2,
) -> nn.Sequential:
    """``n_hidden`` layers of Linear (+ BatchNorm) + LeakyReLU, then a linear head (the reference MLP).

    Each LeakyReLU runs in place on the output of the layer before it: neither BatchNorm1d's nor
    Linear's backward needs its output, so autograd allows it, and a pass saves one activation.
    """
    layers: list[nn.Module] = []
    last = in_dim
    for _ in range(n_hidden):
        layers.append(nn.Linear(last, hidden_size))
        if batch_norm:
            layers.append(nn.BatchNorm1d(hidden_size))
        layers.append(nn.LeakyReLU(negative_slope, inplace=negative_slope > 0))
        last = hidden_size
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class SkillEncoder(nn.Module):
    """q(z | a_{0:L}, s_{0:L}): a one-layer GRU (or LSTM) over the window, then (mu, log_std).

    :param use_states: feed ``concat(a_t, s_t)`` per step, as the reference does; else ``a_t`` only.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        latent_dim: int,
        hidden_size: int = 128,
        cell: str = "gru",
        use_states: bool = True,
        log_std_bounds: tuple[float, float] = (-10.0, 2.0),
        obs_features: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        if cell not in ENCODER_CELLS:
            raise ValueError(f"encoder cell must be 'gru' or 'lstm', not {cell!r}")
        self.use_states = use_states
        self.log_std_bounds = tuple(log_std_bounds)
        self.obs_norm = ObsNormalizer(obs_dim, obs_features)
        in_dim = action_dim + (self.obs_norm.out_dim if use_states else 0)
        rnn_cls = nn.GRU if cell == "gru" else nn.LSTM
        self.rnn = rnn_cls(in_dim, hidden_size, num_layers=1, batch_first=True)
        self.head = nn.Linear(hidden_size, 2 * latent_dim)

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (mu, log_std) of q; ``states`` (B, >=L, S), ``actions`` (B, L, A)."""
        x = actions
        if self.use_states:
            x = torch.cat([actions, self.obs_norm(states[:, : actions.shape[1]])], dim=-1)
        out, _ = self.rnn(x)
        mu, log_std = self.head(out[:, -1]).chunk(2, dim=-1)
        return mu, log_std.clamp(*self.log_std_bounds)


class SkillDecoder(nn.Module):
    """p(a_t | z, s_t): a closed-loop MLP on ``concat(s_t, z)``.

    With ``squash`` the output passes through tanh, in training and at run time alike, so the
    decoder never emits actions outside the env's [-1, 1] box that it was not trained on.

    The first layer ``W [s; z] + b`` runs as ``W_s s + (W_z z + b)`` on the two column blocks of
    its one weight (the state dict is that of the MLP on the concatenation), so ``z`` may be
    given once per window and broadcast over its steps (:meth:`SkillModel.reconstruct`): it is
    projected once, and nothing is concatenated or repeated.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        latent_dim: int,
        hidden_size: int = 128,
        n_hidden: int = 5,
        batch_norm: bool = True,
        squash: bool = True,
        obs_features: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.squash = squash
        self.obs_norm = ObsNormalizer(obs_dim, obs_features)
        self.net = mlp(self.obs_norm.out_dim + latent_dim, action_dim, hidden_size, n_hidden, batch_norm)

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Actions for ``obs`` (..., S) under skills ``z`` (..., nz).

        The leading dims of ``z`` broadcast against those of ``obs``: (N, S) with (N, nz), or a
        window (B, L, S) with (B, 1, nz); the output has the leading dims of the broadcast.
        """
        first = self.net[0]
        n_obs = self.obs_norm.out_dim
        h = F.linear(self.obs_norm(obs), first.weight[:, :n_obs])
        hz = F.linear(z, first.weight[:, n_obs:], first.bias)
        # In place where the shapes allow (the product's backward keeps its inputs, not its output).
        h = h.add_(hz) if torch.broadcast_shapes(h.shape, hz.shape) == h.shape else h + hz
        lead = h.shape[:-1]
        out = h.reshape(-1, h.shape[-1])  # BatchNorm1d takes (N, C)
        for i, layer in enumerate(self.net):
            if i > 0:
                out = layer(out)
        out = out.reshape(*lead, out.shape[-1])
        return torch.tanh(out) if self.squash else out


class SkillPrior(nn.Module):
    """p(z | s_0): a diagonal Gaussian from an MLP on the first state of the skill."""

    def __init__(
        self,
        obs_dim: int,
        latent_dim: int,
        hidden_size: int = 128,
        n_hidden: int = 6,
        batch_norm: bool = True,
        log_std_bounds: tuple[float, float] = (-10.0, 2.0),
        obs_features: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.log_std_bounds = tuple(log_std_bounds)
        self.obs_norm = ObsNormalizer(obs_dim, obs_features)
        self.net = mlp(self.obs_norm.out_dim, 2 * latent_dim, hidden_size, n_hidden, batch_norm)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (mu, log_std) of p(z | obs)."""
        mu, log_std = self.net(self.obs_norm(obs)).chunk(2, dim=-1)
        return mu, log_std.clamp(*self.log_std_bounds)
