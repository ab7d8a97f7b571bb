"""Replay buffers: one for skill transitions (each carries the discount gamma**k of its k env steps), and pickling any at its fill."""

from __future__ import annotations

import copyreg
import os
import pickle
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_helios.common.errors import HeliosError


def _filled_rows(buffer: ReplayBuffer) -> int:
    """Rows of ``buffer`` that hold data: all once it has wrapped, else up to ``pos`` and the row at ``pos`` (where
    ``optimize_memory_usage`` keeps the last next observation)."""
    return buffer.buffer_size if buffer.full else min(buffer.pos + 1, buffer.buffer_size)


def _is_capacity_array(value: Any, buffer_size: int) -> bool:
    return isinstance(value, np.ndarray) and value.ndim > 0 and value.shape[0] == buffer_size


def replay_buffer_reduce(buffer: ReplayBuffer) -> tuple[Any, ...]:
    """A ``__reduce__`` value of ``buffer`` that holds only its filled rows; unpickling rebuilds it at its capacity.

    SB3 pickles every row of a buffer's capacity (a 1 M-transition kitchen buffer is ~0.5 GB
    however few transitions it holds). The rows past the fill of a buffer that has not wrapped
    still hold the value they were made with: each array keeps one of them (its blank row) and
    gets the others back from it, so the buffer loads as it was saved, by SB3's
    ``load_replay_buffer`` or ``pickle.load``.
    """
    state = dict(buffer.__getstate__())  # (HerReplayBuffer's drops its env)
    size, fill = buffer.buffer_size, _filled_rows(buffer)
    cut: dict[tuple[str, ...], np.ndarray] = {}  # where an array was cut -> its blank row
    if fill < size:
        for key, value in list(state.items()):
            if _is_capacity_array(value, size):
                state[key], cut[(key,)] = value[:fill], value[fill].copy()
            elif isinstance(value, dict):  # DictReplayBuffer's observations
                state[key] = dict(value)
                for name, array in value.items():
                    if _is_capacity_array(array, size):
                        state[key][name], cut[(key, name)] = array[:fill], array[fill].copy()
    return restore_replay_buffer, (type(buffer), state, size, cut)


def restore_replay_buffer(
    cls: type[ReplayBuffer], state: dict[str, Any], buffer_size: int, cut: dict[tuple[str, ...], np.ndarray]
) -> ReplayBuffer:
    """The buffer :func:`replay_buffer_reduce` pickled, at its capacity ``buffer_size``."""
    for path, blank in cut.items():
        holder = state if len(path) == 1 else state[path[0]]
        rows = holder[path[-1]]
        shape = (buffer_size, *rows.shape[1:])
        # Zeros (SB3's blank) as SB3 allocates them: the pages past the fill are not touched until written.
        full = np.zeros(shape, dtype=rows.dtype) if not blank.any() else np.full(shape, blank, dtype=rows.dtype)
        full[: len(rows)] = rows
        holder[path[-1]] = full
    buffer = cls.__new__(cls)
    if hasattr(buffer, "__setstate__"):
        buffer.__setstate__(state)
    else:
        buffer.__dict__.update(state)
    return buffer


def save_replay_buffer_at_fill(buffer: ReplayBuffer, path: str | os.PathLike) -> None:
    """Pickle ``buffer`` (of any SB3 class) at its fill (:func:`replay_buffer_reduce`): ``load_replay_buffer`` reads it."""
    with open(path, "wb") as handle:
        pickler = pickle.Pickler(handle, protocol=pickle.HIGHEST_PROTOCOL)
        pickler.dispatch_table = {**copyreg.dispatch_table, type(buffer): replay_buffer_reduce}
        pickler.dump(buffer)


class SkillReplayBuffer(ReplayBuffer):
    """:class:`ReplayBuffer` that stores ``info["skill_steps"]`` (k) and samples ``discounts = gamma**k``.

    A skill that runs its full L steps is discounted by gamma**L, one cut short by termination or
    truncation after k steps by gamma**k; SAC's target uses ``ReplayBufferSamples.discounts``
    in place of gamma (the hook SB3's ``NStepReplayBuffer`` uses). Timeouts stay non-terminal
    (``handle_timeout_termination``), exactly as in SB3.

    It pickles at its fill (:func:`replay_buffer_reduce`), so ``HeliosSAC.save_replay_buffer`` does too.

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

    def __reduce__(self) -> tuple[Any, ...]:
        return replay_buffer_reduce(self)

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
