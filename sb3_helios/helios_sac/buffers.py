"""A replay buffer for skill transitions: each one carries the discount gamma**k of its k env steps."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_helios.common.errors import HeliosError


class SkillReplayBuffer(ReplayBuffer):
    """:class:`ReplayBuffer` that stores ``info["skill_steps"]`` (k) and samples ``discounts = gamma**k``.

    A skill that runs its full L steps is discounted by gamma**L, one cut short by termination or
    truncation after k steps by gamma**k; SAC's target uses ``ReplayBufferSamples.discounts``
    in place of gamma (the hook SB3's ``NStepReplayBuffer`` uses). Timeouts stay non-terminal
    (``handle_timeout_termination``), exactly as in SB3.

    :param gamma: the per-env-step discount factor.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        gamma: float = 0.99,
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        if isinstance(observation_space, spaces.Dict):
            raise HeliosError("SkillReplayBuffer stores flat observations; the skill wrapper's observation is a flat Box")
        self.gamma = float(gamma)
        self.skill_steps = np.ones((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        try:
            steps = [int(info["skill_steps"]) for info in infos]
        except KeyError:
            raise HeliosError(
                "a transition has no info['skill_steps']: HeliosSAC needs its env wrapped in "
                "SkillActionWrapper (model.wrap_env(env) or SkillActionWrapper(env, skill_model))"
            ) from None
        # Written before super().add() advances self.pos.
        self.skill_steps[self.pos] = np.asarray(steps, dtype=np.float32)
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        # ReplayBuffer._get_samples draws its env indices internally; the discounts need the same
        # ones, so the gathering is done here (same logic as SB3 2.9).
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        discounts = self.gamma ** self.skill_steps[batch_inds, env_indices].astype(np.float64)
        return ReplayBufferSamples(
            observations=self.to_torch(self._normalize_obs(self.observations[batch_inds, env_indices, :], env)),
            actions=self.to_torch(self.actions[batch_inds, env_indices, :]),
            next_observations=self.to_torch(self._normalize_obs(next_obs, env)),
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self.to_torch(self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)),
            discounts=self.to_torch(discounts.reshape(-1, 1).astype(np.float32)),
        )
