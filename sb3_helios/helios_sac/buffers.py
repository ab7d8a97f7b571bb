"""Replay buffers: one for skill transitions (each carries the discount gamma**k of its k env steps), and pickling any at its fill."""

from __future__ import annotations

import copyreg
import os
import pickle
import zlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_helios.common.errors import HeliosError

Place = tuple[str, ...]  # an array's place in a buffer's state: (attribute,) or (attribute, key of its dict)
Packed = tuple[str, tuple[int, ...], bytes]  # an array's dtype, shape and bytes, shuffled and compressed (_pack)

# zlib's level for the packed arrays (:func:`_pack`): on a kitchen buffer's observations 0.782 of their bytes at level 1,
# 0.775 at level 6 in twice the time.
PACK_LEVEL = 1


def _filled_rows(buffer: ReplayBuffer) -> int:
    """Rows of ``buffer`` that hold data: all once it has wrapped, else up to ``pos`` and the row at ``pos`` (where
    ``optimize_memory_usage`` keeps the last next observation)."""
    return buffer.buffer_size if buffer.full else min(buffer.pos + 1, buffer.buffer_size)


def _is_capacity_array(value: Any, buffer_size: int, n_envs: int) -> bool:
    """An SB3 buffer's array of a row per transition, (buffer_size, n_envs, ...): not, say, HerReplayBuffer's
    ``_current_ep_start`` of (n_envs,), whose length may equal ``buffer_size`` too."""
    return isinstance(value, np.ndarray) and value.ndim > 1 and value.shape[:2] == (buffer_size, n_envs)


def _capacity_paths(state: dict[str, Any], buffer_size: int) -> list[Place]:
    """Where ``state`` holds an array with a row per transition: at the top or in a dict (DictReplayBuffer's observations)."""
    n_envs = int(state.get("n_envs", 1))
    paths: list[Place] = []
    for key, value in state.items():
        if _is_capacity_array(value, buffer_size, n_envs):
            paths.append((key,))
        elif isinstance(value, dict):
            paths += [(key, name) for name, array in value.items() if _is_capacity_array(array, buffer_size, n_envs)]
    return paths


def _get(state: dict[str, Any], path: Place) -> Any:
    return state[path[0]] if len(path) == 1 else state[path[0]][path[1]]


def _put(state: dict[str, Any], path: Place, value: Any) -> None:
    (state if len(path) == 1 else state[path[0]])[path[-1]] = value


def _bits(array: np.ndarray) -> np.ndarray:
    """``array`` (rows, n_envs, *shape) as unsigned integers of its item size, (rows, n_envs, values): compared bit for bit."""
    array = np.ascontiguousarray(array)
    envs = array.shape[1] if array.ndim > 1 else 1
    size = array.dtype.itemsize
    return array.reshape(array.shape[0], envs, -1).view(f"u{size}" if size in (1, 2, 4, 8) else "u1")


def _differs_from_next_row(next_obs: np.ndarray, obs: np.ndarray, rows: int) -> np.ndarray:
    """Where (row, env) ``next_obs[i]`` is not bit for bit ``obs[(i + 1) % len(obs)]``, for the first ``rows`` rows."""
    size, new, old = len(obs), _bits(next_obs), _bits(obs)
    differs = np.empty((rows, new.shape[1]), dtype=bool)
    step = max(1, (1 << 22) // max(1, new[0].nbytes))  # rows compared at a time (~4 MB)
    for start in range(0, rows, step):
        stop = min(start + step, rows)
        differs[start:stop] = (new[start:stop] != old[np.arange(start + 1, stop + 1) % size]).any(axis=2)
    return differs


def _pack(array: np.ndarray) -> Packed:
    """``array`` byte-shuffled and zlib-compressed: its bytes in planes (byte, value, row), so each value's bytes of one
    significance are in a run over the rows, where a slowly changing or constant value compresses well."""
    rows, values = array.shape[0], int(np.prod(array.shape[1:], dtype=np.int64))
    planes = np.ascontiguousarray(array).view(np.uint8).reshape(rows, values, array.dtype.itemsize).transpose(2, 1, 0)
    return array.dtype.str, array.shape, zlib.compress(np.ascontiguousarray(planes), PACK_LEVEL)


def _unpack(packed: Packed) -> np.ndarray:
    dtype, shape, data = np.dtype(packed[0]), tuple(packed[1]), packed[2]
    array = np.empty(shape, dtype=dtype)  # (writable, as SB3's)
    rows, values = shape[0], int(np.prod(shape[1:], dtype=np.int64))
    planes = np.frombuffer(zlib.decompress(data), dtype=np.uint8).reshape(dtype.itemsize, values, rows)
    array.view(np.uint8).reshape(rows, values, dtype.itemsize)[...] = planes.transpose(2, 1, 0)
    return array


def _packable(value: Any) -> bool:
    return isinstance(value, np.ndarray) and value.ndim > 0 and value.dtype.kind in "biufc"


def replay_buffer_reduce(buffer: ReplayBuffer) -> tuple[Any, ...]:
    """A ``__reduce__`` value of ``buffer`` that holds only its filled rows, small; unpickling rebuilds it at its capacity.

    SB3 pickles every row of a buffer's capacity (a 1 M-transition kitchen buffer is ~0.5 GB
    however few transitions it holds). Here:

    * the rows past the fill of a buffer that has not wrapped still hold the value they were made
      with: each array keeps one of them (its blank row) and gets the others back from it;
    * a next observation is the following row's observation but at an episode's end: only those
      that differ from it, bit for bit, are kept, with a mask of where they go (``next_observations``
      of a ReplayBuffer, or each key of a DictReplayBuffer's; ``optimize_memory_usage`` has none);
    * every numeric array is byte-shuffled and zlib-compressed (:func:`_pack`).

    The buffer loads exactly as it was saved, by SB3's ``load_replay_buffer`` or ``pickle.load``
    (:func:`restore_packed_replay_buffer`).
    """
    state = {key: dict(value) if isinstance(value, dict) else value for key, value in buffer.__getstate__().items()}
    size, fill = buffer.buffer_size, _filled_rows(buffer)
    paths = _capacity_paths(state, size)
    differ: dict[Place, np.ndarray] = {}  # next observations' place -> where they are not the following observations
    for path in paths:
        if path[0] == "next_observations" and ("observations", *path[1:]) in paths:
            obs_path, next_obs = ("observations", *path[1:]), _get(state, path)
            if _get(state, obs_path).shape == next_obs.shape and _get(state, obs_path).dtype == next_obs.dtype:
                differ[path] = _differs_from_next_row(next_obs, _get(state, obs_path), fill)
    cut: dict[Place, np.ndarray] = {}  # where an array was cut -> its blank row
    for path in paths:
        array = _get(state, path)
        if fill < size:
            cut[path] = array[fill].copy()
        if path in differ:
            _put(state, path, array[:fill][differ[path]])  # the next observations that are not the following ones
        elif fill < size:
            _put(state, path, array[:fill])
    packed: dict[Place, Packed] = {}
    for key, value in state.items():
        for path, array in [((key, k), v) for k, v in value.items()] if isinstance(value, dict) else [((key,), value)]:
            if _packable(array):
                packed[path] = _pack(array)
                _put(state, path, None)
    shifted = {path: (("observations", *path[1:]), _pack(mask)) for path, mask in differ.items()}
    return restore_packed_replay_buffer, (type(buffer), state, size, cut, shifted, packed)


def restore_packed_replay_buffer(
    cls: type[ReplayBuffer],
    state: dict[str, Any],
    buffer_size: int,
    cut: dict[Place, np.ndarray],
    shifted: dict[Place, tuple[Place, Packed]],
    packed: dict[Place, Packed],
) -> ReplayBuffer:
    """The buffer :func:`replay_buffer_reduce` pickled, at its capacity ``buffer_size``: ``packed`` holds its arrays
    (:func:`_pack`), ``shifted`` where its next observations are not the following observations, and ``cut`` the
    blank row of each array cut at its fill."""
    for path, array in packed.items():
        _put(state, path, _unpack(array))
    for path, (obs_path, differs) in shifted.items():
        obs, differs = _get(state, obs_path), _unpack(differs)  # its filled rows, and its blank row after them if it was cut
        following = np.concatenate([obs[1:], cut[obs_path][None] if obs_path in cut else obs[:1]])
        following[differs] = _get(state, path)
        _put(state, path, following)
    return restore_replay_buffer(cls, state, buffer_size, cut)


def restore_replay_buffer(
    cls: type[ReplayBuffer], state: dict[str, Any], buffer_size: int, cut: dict[Place, np.ndarray]
) -> ReplayBuffer:
    """A buffer of ``state`` whose arrays in ``cut`` hold their filled rows, at its capacity ``buffer_size``.

    Pickles written before the next observations were deduplicated and packed call this alone: they still load.
    """
    for path, blank in cut.items():
        holder = state if len(path) == 1 else state[path[0]]
        rows = holder[path[-1]]
        shape = (buffer_size, *rows.shape[1:])
        # Zeros (SB3's blank) as SB3 allocates them: the pages past the fill are not touched until written. (Objects,
        # HerReplayBuffer's infos of {}: the blank row's, shared by the rows past the fill, which SB3 replaces whole.)
        zeros = not rows.dtype.hasobject and not blank.any()
        full = np.zeros(shape, dtype=rows.dtype) if zeros else np.full(shape, blank, dtype=rows.dtype)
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
