"""The evaluation protocol, one for ``train``, ``bench`` and ``evaluate``: the env, the episodes, their seeds, subtasks and success.

A policy (deterministic or stochastic) is evaluated for ``n`` episodes on an env of its own:
the domain's env -> its task info (the kitchen's :class:`~sb3_helios.envs.kitchen.SubtaskInfo`) -> the model's
skill wrapper (skill methods; the flat ones act on the raw env). Episode i is seeded ``seed + i``, by default
:data:`EVAL_SEED` + i (``train`` and ``bench``; ``helios-sb3 evaluate`` takes ``--seed``): the same
episodes at every evaluation point, for every method and training seed, so two curves differ by
their policies only. An episode's subtasks are the tasks completed
by its last step (``info['tasks_completed']``), its success is all the env's tasks done, its
length counts env steps (a skill reports the env steps it took), its return sums the env's
rewards. Torch's RNG is forked around the episodes: the stochastic policy's draws leave a
training run's random stream as it was.

Its callers: :class:`~sb3_helios.training.callbacks.SubtaskEvalCallback` (``train``:
``evaluations.npz`` on the agent-step grid), :class:`~sb3_helios.benchmark.evaluations.LearningCurveCallback`
(``bench``: both policies on the env-step grid, ``evaluations.csv`` and an ``evaluations.npz``) and
:func:`~sb3_helios.evaluate.evaluate_model` (``helios-sb3 evaluate``: the JSON report). Both
callbacks derive from :class:`EvalEnvCallback`, which owns the env; they decide when to evaluate
and what to record. Both write ``evaluations.npz`` by :func:`write_evaluations_npz`, in the layout of
SB3's ``EvalCallback`` (which rl_zoo3's plot scripts read).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_path
from sb3_helios.methods import SKILL_LOAD_FAMILY
from sb3_helios.training.envs import env_domain

#: Episode i of every evaluation is seeded EVAL_SEED + i (away from the training seeds).
EVAL_SEED = 1_000_000
#: The two policies of a model: its mean action, and a sample of its action distribution.
MODES: tuple[str, ...] = ("deterministic", "stochastic")


@dataclass
class EpisodeResult:
    """One evaluation episode."""

    episode_return: float
    env_steps: int
    tasks_completed: list[str]
    success: bool


@dataclass
class PolicyEvaluation:
    """One policy's episodes of one evaluation, and what the callers record of them."""

    deterministic: bool
    episodes: list[EpisodeResult]

    @property
    def mode(self) -> str:
        """``'deterministic'`` or ``'stochastic'`` (:data:`MODES`)."""
        return MODES[0] if self.deterministic else MODES[1]

    @property
    def subtasks(self) -> np.ndarray:
        """Subtasks completed in each episode (int64)."""
        return np.array([len(e.tasks_completed) for e in self.episodes], dtype=np.int64)

    @property
    def returns(self) -> np.ndarray:
        """Each episode's return (float64)."""
        return np.array([e.episode_return for e in self.episodes], dtype=np.float64)

    @property
    def lengths(self) -> np.ndarray:
        """Each episode's length in env steps (int64)."""
        return np.array([e.env_steps for e in self.episodes], dtype=np.int64)

    @property
    def successes(self) -> np.ndarray:
        """Whether each episode completed all the env's tasks."""
        return np.array([e.success for e in self.episodes], dtype=bool)

    @property
    def mean_subtasks(self) -> float:
        """Mean subtasks completed over the episodes."""
        return float(self.subtasks.astype(np.float64).mean())

    @property
    def std_subtasks(self) -> float:
        """Their standard deviation over the episodes (numpy's, ddof 0)."""
        return float(self.subtasks.astype(np.float64).std())

    @property
    def success_rate(self) -> float:
        """Fraction of the episodes that completed every task."""
        return float(np.mean(self.successes))

    def tasks_done(self, tasks: Sequence[str]) -> np.ndarray:
        """(episodes, tasks) int8: 1 where the episode completed that task (in ``tasks``' order), else 0."""
        done = [[int(task in e.tasks_completed) for task in tasks] for e in self.episodes]
        return np.array(done, dtype=np.int8).reshape(len(self.episodes), len(tasks))


#: The per-episode arrays of one policy's evaluation in ``evaluations.npz``, each (points, episodes):
#: SB3's ``EvalCallback`` names (returns, lengths in env steps, successes), plus the subtasks completed.
EPISODE_KEYS: tuple[str, ...] = ("results", "ep_lengths", "successes", "subtasks")
#: Which tasks each episode completed, (points, episodes, tasks) int8, the tasks named by ``task_names``: 1 done,
#: 0 not, -1 unknown (a point evaluated before this array existed). Optional: older files lack it.
TASKS_KEY = "tasks_done"


def episode_arrays(result: PolicyEvaluation, tasks: Sequence[str] | None = None) -> dict[str, list]:
    """One evaluation's row of each of the :data:`EPISODE_KEYS` arrays (and of :data:`TASKS_KEY`, given the ``tasks``)."""
    arrays = {"results": result.returns.tolist(), "ep_lengths": result.lengths.tolist(),
              "successes": result.successes.tolist(), "subtasks": result.subtasks.tolist()}  # fmt: skip
    if tasks is not None:
        arrays[TASKS_KEY] = result.tasks_done(tasks).tolist()
    return arrays


def stack_points(
    points: Sequence[Mapping[str, Sequence]], suffix: str = "", n_tasks: int | None = None
) -> dict[str, np.ndarray]:
    """The :data:`EPISODE_KEYS` arrays (points, episodes) of per-point rows (:func:`episode_arrays`), named ``key + suffix``.

    With ``n_tasks``, also :data:`TASKS_KEY` (points, episodes, n_tasks), -1 for the points without it.
    """
    arrays = {key + suffix: np.asarray([point[key] for point in points]) for key in EPISODE_KEYS}
    if n_tasks is not None:
        rows = [point[TASKS_KEY] if TASKS_KEY in point else np.full((len(point["subtasks"]), n_tasks), -1) for point in points]
        episodes = len(points[0]["subtasks"]) if points else 0
        arrays[TASKS_KEY + suffix] = np.asarray(rows, dtype=np.int8).reshape(len(points), episodes, n_tasks)
    return arrays


def read_evaluations_npz(path: str | os.PathLike | None) -> dict[str, np.ndarray]:
    """The arrays of an ``evaluations.npz`` ({} without one)."""
    if path is None or not Path(path).is_file():
        return {}
    with np.load(path) as old:
        return {key: old[key] for key in old.files}


def write_evaluations_npz(path: str | os.PathLike, arrays: Mapping[str, Any]) -> None:
    """Replace ``evaluations.npz`` atomically: SB3's ``EvalCallback`` layout (``timesteps``, ``results``, ``ep_lengths``, ...)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **{key: np.asarray(value) for key, value in arrays.items()})


# --------------------------------------------------------------------------- the env
def make_eval_env(model: Any, family: str, env_kwargs: Mapping[str, Any], render_mode: str | None = None,
                  frames: list | None = None, frame_stride: int = 1, frame_steps: list | None = None,
                  env_id: str | None = None) -> gym.Env:  # fmt: skip
    """The env (+ frame capture after env steps) -> its task info -> the model's skill wrapper (skill models).

    The env and its task info are ``env_id``'s domain's (:mod:`sb3_helios.domains`; None: the default).

    :param family: the model's load family (:attr:`sb3_helios.methods.MethodSpec.load_family`):
        ``'helios'`` (any HeliosSAC) acts through ``model.wrap_env``; the others on the raw env.
    :param frames: a list that receives a rendered frame after reset and after every ``frame_stride``-th env step.
    :param frame_steps: a list that receives the env step of each frame.
    """
    # No Gymnasium passive checker: its shared-object warnings about the kitchen's dict observations
    # are noise behind the flat view (as in training).
    domain = env_domain(env_id)
    env: gym.Env = domain.make_env(render_mode=render_mode, **{"disable_env_checker": True, **env_kwargs})
    if frames is not None:
        env = FrameCapture(env, frames, stride=frame_stride, steps=frame_steps)
    env = domain.task_info(env)
    if family == SKILL_LOAD_FAMILY:
        env = model.wrap_env(env, return_actions=False)
    return env


class FrameCapture(gym.Wrapper):
    """Render after reset, every ``stride``-th env step and the episode's last (inside the skill wrapper, so any env step can be a frame).

    :param steps: a list that receives the env step of each frame (0 for the reset frame).
    """

    def __init__(self, env: gym.Env, frames: list, stride: int = 1, steps: list | None = None) -> None:
        super().__init__(env)
        self.frames, self.stride, self.steps = frames, max(int(stride), 1), steps
        self._t = 0

    def _capture(self) -> None:
        self.frames.append(self.env.render())
        if self.steps is not None:
            self.steps.append(self._t)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        out = self.env.reset(**kwargs)
        self._t = 0
        self._capture()
        return out

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self._t += 1
        if self._t % self.stride == 0 or out[2] or out[3]:
            self._capture()
        return out


def find_skill_wrapper(env: gym.Env) -> Any:
    """The SkillActionWrapper in ``env``'s wrapper chain."""
    from sb3_helios.envs.skill_wrapper import SkillActionWrapper

    current: Any = env
    while current is not None:
        if isinstance(current, SkillActionWrapper):
            return current
        current = getattr(current, "env", None)
    raise HeliosError("the evaluation env has no SkillActionWrapper")


# --------------------------------------------------------------------------- the episodes
def run_episode(model: Any, env: gym.Env, seed: int, deterministic: bool, skills: list[np.ndarray] | None = None,
                n_tasks: int | None = None) -> EpisodeResult:  # fmt: skip
    """One episode from ``env.reset(seed=seed)``; appends the latent skills z the decoder ran to ``skills`` (skill models).

    :param n_tasks: the env's number of tasks: the episode succeeds when it completes them all
        (the kitchen drops completed tasks from its list, so the env cannot say); None: no success.
    """
    wrapper = find_skill_wrapper(env) if skills is not None else None
    obs, info = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = model.predict(obs, deterministic=deterministic)
        if wrapper is not None:
            skills.append(np.asarray(wrapper.latent(action), dtype=np.float64))  # type: ignore[union-attr]
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        steps += int(info.get("skill_steps", 1))
        done = bool(terminated or truncated)
    tasks = list(info.get("tasks_completed", ()))
    return EpisodeResult(total, steps, tasks, n_tasks is not None and len(tasks) >= n_tasks)


def evaluate_episodes(model: Any, env: gym.Env, n_episodes: int, n_tasks: int, deterministic: bool = True,
                      seed: int = EVAL_SEED, skills: list[np.ndarray] | None = None) -> PolicyEvaluation:  # fmt: skip
    """The protocol: ``n_episodes`` episodes of one policy, episode i seeded ``seed + i``, torch's RNG left as it was.

    :param skills: a list that receives the latent skill of every decision (skill models).
    """
    device = getattr(model, "device", None)
    devices = [device] if isinstance(device, torch.device) and device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        episodes = [run_episode(model, env, seed + i, deterministic, skills, n_tasks) for i in range(int(n_episodes))]
    return PolicyEvaluation(bool(deterministic), episodes)


class EvalEnvCallback(BaseCallback):
    """Base of the evaluators that run during training: the protocol's env, built from the model when training starts.

    Subclasses decide when to evaluate (:meth:`evaluate`) and what to record. The env is closed
    at the end of training, or by :meth:`close` (after an interruption).

    :param family: the model's load family (how :func:`make_eval_env` builds its env).
    :param env_kwargs: the evaluation env (its tasks decide success).
    :param n_episodes: episodes per policy and evaluation.
    :param env_id: the env's id (its domain: the env, its tasks); None: the default domain's.
    """

    def __init__(self, family: str, env_kwargs: Mapping[str, Any], n_episodes: int, verbose: int = 0,
                 env_id: str | None = None) -> None:  # fmt: skip
        super().__init__(verbose)
        self.family, self.env_kwargs, self.n_episodes = family, dict(env_kwargs), int(n_episodes)
        self.env_id = env_id
        self._env: gym.Env | None = None

    @property
    def tasks(self) -> list[str]:
        """The evaluation env's tasks (an episode succeeds when it completes them all)."""
        return list(env_domain(self.env_id).task_names(self.env_kwargs))

    @property
    def n_tasks(self) -> int:
        """The evaluation env's number of tasks."""
        return len(self.tasks)

    def _init_callback(self) -> None:
        self.close()
        self._env = make_eval_env(self.model, self.family, self.env_kwargs, env_id=self.env_id)

    def evaluate(self, deterministic: bool = True) -> PolicyEvaluation:
        """The model's current policy, evaluated by the protocol."""
        if self._env is None:
            raise HeliosError("evaluation before the callback was initialised (init_callback)")
        return evaluate_episodes(self.model, self._env, self.n_episodes, self.n_tasks, deterministic)

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Close the evaluation env (again: a no-op)."""
        if self._env is not None:
            self._env.close()
            self._env = None
