"""Overlap env collection with the gradient step: the next env step runs while the update does.

SB3's off-policy loop alternates ``collect_rollouts`` (pick an action, ``env.step``, store the
transition) and ``train`` (the gradient steps), one after the other on one core. With the train
env in a worker process (:func:`subproc_vec_env`), the next env step can run on another core
while the update runs:

1. at the end of a rollout, when an update will follow, :class:`OverlapCollectionMixin` picks the
   next action with the current policy and sends it to the worker (``step_async``);
2. the update runs while the worker decodes the skill and steps the env (for HELIOS: L decoder
   calls and L env steps);
3. the next rollout takes that action as its first, and ``env.step`` only waits for the result
   (``step_wait``).

**The one-update lag.** The first action of each rollout is chosen by the policy *before* the
update that precedes it, not after it: with ``train_freq=1`` every action comes from the policy
of one update earlier than in the exact loop (an SB3 run with more envs or a larger
``train_freq`` lags the same way, by one update on the first step of each rollout). Warm-up
actions (before ``learning_starts``) are unaffected, and so is everything else: each stored
transition is the action that was executed, the updates see the same replay data, callbacks run
at the same points. It is exact mode (SB3's loop, the default) that reproduces the runs before
the speed work; overlapped runs are deterministic under a seed, but draw their random numbers in a
different order, so they are not the exact runs.

Use :func:`enable_overlap` on a model (any SB3 off-policy algorithm: SAC, HeliosSAC and its
subclasses, the baselines) whose env came from :func:`subproc_vec_env`; with a DummyVecEnv the
same lag applies but nothing runs in parallel.
"""

from __future__ import annotations

from abc import ABC
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_helios.common.errors import HeliosError


class PrefetchVecEnv(VecEnvWrapper):
    """A VecEnv whose next step can be sent ahead (:meth:`send_ahead`) and collected by ``step``.

    ``step(actions)`` after ``send_ahead(actions)`` (the same array) only waits for the step
    already under way; any other use is a plain step. ``reset`` and ``close`` first collect (and
    drop) a step still under way.
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self._sent: np.ndarray | None = None

    @property
    def pending(self) -> bool:
        """Whether a step was sent ahead and not yet collected."""
        return self._sent is not None

    def send_ahead(self, actions: np.ndarray) -> None:
        """Start the step of ``actions`` now; the next ``step(actions)`` collects it."""
        if self._sent is not None:
            raise HeliosError("a step is already under way; collect it with step() before sending another")
        self.venv.step_async(actions)
        self._sent = actions

    def step_async(self, actions: np.ndarray) -> None:
        if self._sent is None:
            self.venv.step_async(actions)
            return
        if actions is not self._sent and not np.array_equal(actions, self._sent):
            raise HeliosError("step() got other actions than the step sent ahead")
        self._sent = None  # already under way

    def step_wait(self) -> VecEnvStepReturn:
        return self.venv.step_wait()

    def drain(self) -> None:
        """Collect and drop a step sent ahead (if any)."""
        if self._sent is not None:
            self._sent = None
            self.venv.step_wait()

    def reset(self) -> Any:
        self.drain()
        return self.venv.reset()

    def close(self) -> None:
        self.drain()
        self.venv.close()


class OverlapCollectionMixin(ABC):  # ABC like BaseAlgorithm: a built model's class can then be swapped
    """``collect_rollouts`` that sends the next step ahead when an update follows (module docstring).

    Put it before an SB3 off-policy algorithm class in the bases (:func:`overlapped`), or use
    :func:`enable_overlap` on a built model.
    """

    _ahead: tuple[np.ndarray, np.ndarray] | None = None

    def _setup_learn(self, total_timesteps: int, *args: Any, **kwargs: Any) -> Any:
        if getattr(self, "use_sde", False):
            raise HeliosError("overlapped collection does not support gSDE (use_sde=True)")
        out = super()._setup_learn(total_timesteps, *args, **kwargs)  # type: ignore[misc]
        env = self.env  # type: ignore[attr-defined]
        if env is not None and not isinstance(env, PrefetchVecEnv):
            self.env = env = PrefetchVecEnv(env)  # type: ignore[attr-defined]
        if not (isinstance(env, PrefetchVecEnv) and env.pending):
            # A step still under way (a learn() that stopped in its update) stays the next rollout's
            # first; a reset above has collected and dropped it, and its action goes too.
            self._ahead = None
        return out

    def set_env(self, env: Any, *args: Any, **kwargs: Any) -> None:
        if isinstance(self.env, PrefetchVecEnv):  # type: ignore[attr-defined]
            self.env.drain()  # type: ignore[attr-defined]
        self._ahead = None
        super().set_env(env, *args, **kwargs)  # type: ignore[misc]

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            return ahead
        return super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: Any,
        train_freq: Any,
        replay_buffer: Any,
        action_noise: Any = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> Any:
        rollout = super().collect_rollouts(  # type: ignore[misc]
            env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
        )
        will_train = self.num_timesteps > 0 and self.num_timesteps > learning_starts  # type: ignore[attr-defined]
        more = self.num_timesteps < self._total_timesteps  # type: ignore[attr-defined]
        if rollout.continue_training and will_train and more and isinstance(env, PrefetchVecEnv) and not env.pending:
            # Chosen now, by the policy before the update that follows (the one-update lag).
            self._ahead = super()._sample_action(learning_starts, action_noise, env.num_envs)  # type: ignore[misc]
            env.send_ahead(self._ahead[0])
        return rollout

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_ahead"]  # type: ignore[misc]


_OVERLAPPED: dict[type, type] = {}


def overlapped(cls: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """The subclass of ``cls`` with :class:`OverlapCollectionMixin` (made once per class)."""
    if issubclass(cls, OverlapCollectionMixin):
        return cls
    if cls not in _OVERLAPPED:
        _OVERLAPPED[cls] = type(
            f"Overlapped{cls.__name__}", (OverlapCollectionMixin, cls), {"__module__": cls.__module__, "__doc__": cls.__doc__}
        )
    return _OVERLAPPED[cls]


def enable_overlap(model: BaseAlgorithm) -> BaseAlgorithm:
    """Make ``model`` collect overlapped from its next ``learn`` on (in place; returns it).

    Its class becomes :func:`overlapped` of its class (saving and loading are unchanged: a zip
    loads with the plain class, in exact mode).
    """
    if not hasattr(model, "replay_buffer"):
        raise HeliosError(f"overlapped collection is for off-policy algorithms, not {type(model).__name__}")
    model.__class__ = overlapped(type(model))
    return model


def _one_thread(factory: Callable[[], gym.Env]) -> Callable[[], gym.Env]:
    def _init() -> gym.Env:
        import torch

        torch.set_num_threads(1)  # the decoder runs on batches of one; the update has the other core
        return factory()

    return _init


def subproc_vec_env(factories: Sequence[Callable[[], gym.Env]], start_method: str | None = None) -> SubprocVecEnv:
    """A SubprocVecEnv of ``factories`` (each env in its own process, one torch thread there)."""
    return SubprocVecEnv([_one_thread(f) for f in factories], start_method=start_method)
