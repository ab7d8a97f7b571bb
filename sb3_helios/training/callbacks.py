"""Callbacks and logger of a training run: atomic checkpoints, subtask-aware evaluation (``evaluations.npz``), a resumable CSV log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, configure
from stable_baselines3.common.vec_env import VecEnv

from sb3_helios.common.io import atomic_path
from sb3_helios.training.envs import tasks_completed
from sb3_helios.training.zips import atomic_save_model, atomic_save_replay_buffer


class AtomicCheckpointCallback(CheckpointCallback):
    """CheckpointCallback with atomic writes; keeps only the newest replay buffer (each can be GBs).

    The buffer is written before the model, so a checkpoint zip implies its buffer is complete.
    """

    def _on_training_start(self) -> None:
        # --resume from a save on the grid whose checkpoint the interruption cut short: write it now.
        if self.n_calls > 0 and self.n_calls % self.save_freq == 0 and not Path(self._checkpoint_path(extension="zip")).exists():
            self._on_step()

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
                buffer_path = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
                atomic_save_replay_buffer(self.model, buffer_path)
                for old in buffer_path.parent.glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                    if old != buffer_path:
                        old.unlink(missing_ok=True)
            atomic_save_model(self.model, self._checkpoint_path(extension="zip"))
            if self.verbose >= 2:
                print(f"Saving model checkpoint to {self._checkpoint_path(extension='zip')}")
        return True


class SaveBestModel(BaseCallback):
    """Called by EvalCallback on a new best mean reward: write ``best_model.zip`` atomically."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        atomic_save_model(self.model, self.path)
        return True


class SubtaskEvalCallback(EvalCallback):
    """EvalCallback that also records subtasks completed per episode and the all-tasks success rate.

    ``evaluations.npz`` holds the standard ``timesteps`` (agent steps), ``results``,
    ``ep_lengths`` (env steps, from the inner Monitor) and ``successes``, plus ``subtasks``;
    it is replaced atomically after each evaluation.

    :param n_tasks: number of tasks of the env; an episode succeeds when all are done.
    :param save_path: the run folder (``evaluations.npz``, ``best_model.zip``).
    :param previous: an earlier ``evaluations.npz`` of this run to continue (``--resume``).
    """

    def __init__(
        self,
        eval_env: VecEnv,
        n_tasks: int,
        save_path: Path,
        previous: Path | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            eval_env,
            callback_on_new_best=SaveBestModel(save_path / "best_model.zip"),
            log_path=str(save_path),
            best_model_save_path=None,
            **kwargs,
        )
        self.n_tasks = int(n_tasks)
        self.npz_path = save_path / "evaluations.npz"
        # SB3 writes its npz non-atomically; let it write a scratch file we then publish.
        self.log_path = str(save_path / ".evaluations_scratch")
        self.evaluations_subtasks: list[list[int]] = []
        self._episode_subtasks: list[int] = []
        if previous is not None and previous.is_file():
            self._load_previous(previous)

    def _load_previous(self, path: Path) -> None:
        with np.load(path) as old:
            self.evaluations_timesteps = [int(t) for t in old["timesteps"]]
            self.evaluations_results = [list(r) for r in old["results"]]
            self.evaluations_length = [list(r) for r in old["ep_lengths"]]
            if "successes" in old:
                self.evaluations_successes = [list(r) for r in old["successes"]]
            if "subtasks" in old:
                self.evaluations_subtasks = [list(r) for r in old["subtasks"]]
        if self.evaluations_results:
            self.best_mean_reward = float(max(np.mean(r) for r in self.evaluations_results))

    def _on_training_start(self) -> None:
        super()._on_training_start()
        # --resume keeps the run's grid (issue 20, fault injection): points after the resumed
        # snapshot (a run killed past its last checkpoint) are trained again, so they are dropped
        # rather than doubled; a point the interruption cut short (killed during its evaluation,
        # or between its checkpoint and its evaluation) is evaluated now rather than lost.
        kept = sum(1 for t in self.evaluations_timesteps if t <= self.num_timesteps)
        if kept < len(self.evaluations_timesteps):
            for name in ("evaluations_timesteps", "evaluations_results", "evaluations_length",
                         "evaluations_successes", "evaluations_subtasks"):  # fmt: skip
                setattr(self, name, getattr(self, name)[:kept])
            self.best_mean_reward = float(max((np.mean(r) for r in self.evaluations_results), default=-np.inf))
        last = self.evaluations_timesteps[-1] if self.evaluations_timesteps else -1
        if self.eval_freq > 0 and self.n_calls > 0 and self.n_calls % self.eval_freq == 0 and last < self.num_timesteps:
            self._on_step()

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        # With a Monitor, evaluate_policy counts only dones that carry the "episode" record.
        if locals_["done"] and ("episode" in info or not locals_.get("is_monitor_wrapped", False)):
            count = tasks_completed(info)
            self._episode_subtasks.append(count)
            if "is_success" not in info:
                self._is_success_buffer.append(count >= self.n_tasks)
            # Recorded before EvalCallback dumps the logger; the last episode's mean stays.
            self.logger.record("eval/subtasks_completed", float(np.mean(self._episode_subtasks)))

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._episode_subtasks = []
        before = len(self.evaluations_timesteps)
        continue_training = super()._on_step()
        if len(self.evaluations_timesteps) > before:
            self.evaluations_subtasks.append(list(self._episode_subtasks))
            self._publish()
        return continue_training

    def _publish(self) -> None:
        arrays: dict[str, Any] = dict(
            timesteps=np.asarray(self.evaluations_timesteps),
            results=np.asarray(self.evaluations_results),
            ep_lengths=np.asarray(self.evaluations_length),
            subtasks=np.asarray(self.evaluations_subtasks),
        )
        if self.evaluations_successes:
            arrays["successes"] = np.asarray(self.evaluations_successes)
        with atomic_path(self.npz_path) as tmp:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)
        Path(f"{self.log_path}.npz").unlink(missing_ok=True)


class _ContinuedCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, started with the rows of an earlier ``progress.csv`` (``--resume``)."""

    def __init__(self, filename: str) -> None:
        previous = Path(filename).read_text() if Path(filename).is_file() else ""
        super().__init__(filename)
        if previous.strip():
            self.file.write(previous if previous.endswith("\n") else previous + "\n")
            self.file.flush()
            self.keys = previous.splitlines()[0].split(self.separator)


def make_logger(save_path: Path, verbose: int, continued: bool) -> Logger:
    """stdout (verbose >= 1) + ``progress.csv`` (+ TensorBoard when installed) in the run folder."""
    formats = ["stdout"] if verbose >= 1 else []
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    logger = configure(str(save_path), formats)
    csv_format = (_ContinuedCSVOutputFormat if continued else CSVOutputFormat)(str(save_path / "progress.csv"))
    logger.output_formats.append(csv_format)
    return logger
