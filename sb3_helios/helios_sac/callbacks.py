"""Env-step and subtask accounting for agents acting through a SkillActionWrapper."""

from __future__ import annotations

from collections import deque

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import safe_mean


class SkillStatsCallback(BaseCallback):
    """Count env steps (``info["skill_steps"]``) and per-episode subtasks (``info["tasks_completed"]``).

    Records ``time/env_steps``, ``rollout/subtasks_mean`` (tasks completed per episode, over the
    last ``stats_window_size`` episodes) and ``rollout/ep_env_len_mean`` (episode length in env
    steps); SB3 writes them at its next log dump. With a HeliosSAC model the count lives in
    ``model.num_env_steps`` and so survives save / load. :meth:`HeliosSAC.learn` adds one itself.

    :param stats_window_size: episodes averaged in the rollout statistics.
    :param max_env_steps: stop training once this many env steps were taken (None: no limit).
    """

    def __init__(self, stats_window_size: int = 100, max_env_steps: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.stats_window_size = int(stats_window_size)
        self.max_env_steps = None if max_env_steps is None else int(max_env_steps)
        self.num_env_steps = 0
        self.episode_subtasks: deque[int] = deque(maxlen=self.stats_window_size)
        self.episode_env_lengths: deque[int] = deque(maxlen=self.stats_window_size)
        self._running_lengths = np.zeros(1, dtype=np.int64)

    def _init_callback(self) -> None:
        # A model without the count (SB3's SAC, BCSAC) is flat: its agent steps so far are its env steps.
        self.num_env_steps = int(getattr(self.model, "num_env_steps", self.model.num_timesteps))
        self._running_lengths = np.zeros(self.training_env.num_envs, dtype=np.int64)

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        steps = np.array([int(info.get("skill_steps", 1)) for info in infos], dtype=np.int64)
        self.num_env_steps += int(steps.sum())
        if hasattr(self.model, "num_env_steps"):
            self.model.num_env_steps = self.num_env_steps
        self._running_lengths += steps
        for idx, done in enumerate(dones):
            if done:
                self.episode_subtasks.append(len(infos[idx].get("tasks_completed", ())))
                self.episode_env_lengths.append(int(self._running_lengths[idx]))
                self._running_lengths[idx] = 0
        self.logger.record("time/env_steps", self.num_env_steps)
        if self.episode_subtasks:
            self.logger.record("rollout/subtasks_mean", safe_mean(list(self.episode_subtasks)))
            self.logger.record("rollout/ep_env_len_mean", safe_mean(list(self.episode_env_lengths)))
        return self.max_env_steps is None or self.num_env_steps < self.max_env_steps
