"""The BC + fine-tune baseline: an SB3 SAC actor cloned from the play data, then SAC on the raw env.

:func:`bc_pretrain_actor` fits the tanh-Gaussian actor of a SAC model to (s, a) pairs by maximum
likelihood (or MSE of its deterministic action); the critics stay freshly initialised. The
fine-tuning is ordinary SB3 SAC (entropy-regularised); :class:`BCSAC` differs from SAC only in
drawing its warm-up actions from the cloned policy instead of uniformly from the box, as the
reference's prior-initialised policy does. A BCSAC zip is an ordinary SAC zip (``SAC.load``
reads it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv
from torch.nn import functional as F

from sb3_helios.common.errors import HeliosError

BC_LOSSES = ("nll", "mse")
#: Data actions are clipped to [-1 + eps, 1 - eps] (box coordinates) before atanh, as for the flat prior.
ACTION_EPS = 1e-3
#: The keyword arguments of :func:`make_bc_model` that configure the cloning (the rest go to BCSAC).
BC_KEYS = ("bc_epochs", "bc_batch_size", "bc_learning_rate", "bc_loss", "obs_key")


class BCSAC(SAC):
    """SB3 SAC whose warm-up actions (before ``learning_starts``) come from its (cloned) policy.

    :param policy_warmup: sample warm-up actions from the stochastic policy; False gives SB3's
        uniform warm-up, i.e. exactly SAC.
    The other parameters are SAC's.
    """

    def __init__(self, *args: Any, policy_warmup: bool = True, **kwargs: Any) -> None:
        self.policy_warmup = bool(policy_warmup)
        super().__init__(*args, **kwargs)

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        # SAC samples its own policy once num_timesteps >= learning_starts: a zero threshold does so from the start.
        return super()._sample_action(0 if self.policy_warmup else learning_starts, action_noise, n_envs)


def _box_actions(model: SAC, actions: np.ndarray) -> np.ndarray:
    """Actions in the [-1, 1] box coordinates SAC's actor emits (``policy.scale_action``)."""
    space = model.action_space
    if not isinstance(space, spaces.Box):
        raise HeliosError(f"behaviour cloning needs a Box action space, not {space}")
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    tol = 1e-5 * np.maximum(1.0, high - low)
    if (actions < low - tol).any() or (actions > high + tol).any():
        raise HeliosError(
            f"the data actions leave the env's action box [{space.low.min():.3g}, {space.high.max():.3g}]; "
            "the tanh-squashed actor cannot produce them: rescale or clip the data"
        )
    return model.policy.scale_action(np.clip(actions, low, high)).astype(np.float32)


def bc_pretrain_actor(
    model: SAC,
    observations: np.ndarray,
    actions: np.ndarray,
    epochs: int = 100,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    loss: str = "nll",
) -> list[float]:
    """Clone (s, a) pairs into ``model``'s actor; returns the mean loss of each epoch.

    ``"nll"``: maximum likelihood of the tanh-Gaussian policy, i.e. of the Gaussian over the
    pre-tanh u = atanh(a) (the tanh Jacobian does not depend on the network); ``"mse"``: mean
    squared error of the deterministic action tanh(mu) to a (the log-std head is not fit and
    SAC's temperature sets the spread). Each epoch is one shuffled pass (RAdam, a fresh
    optimiser: SAC's own actor optimiser state stays untouched). The critics are not trained.

    :param observations: (N, obs_dim) flat observations (the model's observation space).
    :param actions: (N, action_dim) actions in the env's action box.
    :param seed: seeds the shuffling (the network is deterministic given the data).
    """
    if loss not in BC_LOSSES:
        raise HeliosError(f"bc loss must be one of {BC_LOSSES}, not {loss!r}")
    if int(epochs) < 1 or int(batch_size) < 1:
        raise HeliosError(f"bc epochs and batch size must be >= 1 (got {epochs}, {batch_size})")
    if not float(lr) > 0.0:
        raise HeliosError(f"the bc learning rate must be > 0, not {lr}")
    obs_space = model.observation_space
    if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
        raise HeliosError(f"behaviour cloning needs a flat Box observation space, not {obs_space}")
    obs = np.asarray(observations, dtype=np.float32)
    act = np.asarray(actions, dtype=np.float64)
    action_dim = int(np.prod(model.action_space.shape))  # type: ignore[arg-type]
    if obs.ndim != 2 or obs.shape[1] != obs_space.shape[0]:
        raise HeliosError(f"bc observations have shape {obs.shape}; the model expects (N, {obs_space.shape[0]})")
    if act.ndim != 2 or act.shape[1] != action_dim:
        raise HeliosError(f"bc actions have shape {act.shape}; the model expects (N, {action_dim})")
    if len(obs) != len(act) or len(obs) == 0:
        raise HeliosError(f"bc data has {len(obs)} observations for {len(act)} actions; expected as many, at least one")
    if not (np.isfinite(obs).all() and np.isfinite(act).all()):
        raise HeliosError("bc data has NaN/inf values; clean or regenerate the dataset")
    box = _box_actions(model, act)

    actor = model.actor
    device = model.device
    obs_t = th.as_tensor(obs, device=device)
    box_t = th.as_tensor(box, device=device)
    u_t = th.atanh(box_t.clamp(-1.0 + ACTION_EPS, 1.0 - ACTION_EPS))
    gen = th.Generator().manual_seed(int(seed))
    optimizer = th.optim.RAdam(actor.parameters(), lr=float(lr))
    n, batch = len(obs_t), min(int(batch_size), len(obs_t))
    history: list[float] = []
    actor.set_training_mode(True)
    for epoch in range(int(epochs)):
        order = th.randperm(n, generator=gen).to(device)
        total, count = 0.0, 0
        for start in range(0, n, batch):
            idx = order[start : start + batch]
            mean, log_std, _ = actor.get_action_dist_params(obs_t[idx])
            if loss == "nll":
                value = (0.5 * ((u_t[idx] - mean) / log_std.exp()) ** 2 + log_std + 0.5 * math.log(2 * math.pi)).sum(-1).mean()
            else:
                value = F.mse_loss(th.tanh(mean), box_t[idx])
            optimizer.zero_grad(set_to_none=True)
            value.backward()
            optimizer.step()
            item = float(value.detach())
            if not math.isfinite(item):
                raise HeliosError(f"the bc loss became non-finite at epoch {epoch}; lower bc_learning_rate")
            total += item * len(idx)
            count += len(idx)
        history.append(total / count)
    actor.set_training_mode(False)
    return history


def make_bc_model(
    env: GymEnv,
    dataset: Any,
    policy: str = "MlpPolicy",
    bc_epochs: int = 100,
    bc_batch_size: int = 256,
    bc_learning_rate: float = 1e-3,
    bc_loss: str = "nll",
    obs_key: str = "observation",
    seed: int | None = None,
    **hyperparams: Any,
) -> BCSAC:
    """A :class:`BCSAC` on ``env`` whose actor is cloned from every (s, a) pair of a Minari dataset.

    :param dataset: a Minari id, dataset directory or open ``MinariDataset``, or a list of these (see
        :func:`sb3_helios.data.minari_data.load_episodes`); its observation and action sizes must
        be the env's.
    :param obs_key: the entry of dict observations in the dataset (kitchen: ``"observation"``).
    :param seed: the model's seed, also the cloning's shuffling seed (None: 0 for the shuffling).
    :param hyperparams: BCSAC / SAC keyword arguments (a ``zoo_configs/bc.yml`` entry without the
        zoo keys and the ``bc_*`` keys).
    """
    from sb3_helios.data.minari_data import load_episodes

    model = BCSAC(policy, env, seed=seed, **hyperparams)
    obs_space = model.observation_space
    obs_dim = int(obs_space.shape[0]) if isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1 else None
    episodes = load_episodes(dataset, obs_key, 1, obs_dim, int(np.prod(model.action_space.shape)))  # type: ignore[arg-type]
    observations = np.concatenate([o[:-1] for o in episodes.observations], axis=0)
    actions = np.concatenate(episodes.actions, axis=0)
    history = bc_pretrain_actor(model, observations, actions, bc_epochs, bc_batch_size, bc_learning_rate,
                                0 if seed is None else int(seed), bc_loss)  # fmt: skip
    # Plain data on the model: saved in the zip with the other attributes.
    model.bc_info = {
        "dataset_id": episodes.dataset_id, **episodes.sources, "n_episodes": len(episodes), "n_steps": episodes.n_steps,
        "epochs": int(bc_epochs), "batch_size": int(bc_batch_size), "learning_rate": float(bc_learning_rate),
        "loss": bc_loss, "loss_history": history,
    }  # fmt: skip
    return model
