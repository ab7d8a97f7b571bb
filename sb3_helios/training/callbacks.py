"""Callbacks and logger of a training run: atomic checkpoints, subtask-aware evaluation (``evaluations.npz``), a resumable CSV log."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, configure

from sb3_helios.common.io import deferred_interrupts
from sb3_helios.training.evaluation import EvalEnvCallback, read_evaluations_npz, write_evaluations_npz
from sb3_helios.training.zips import atomic_save_model, atomic_save_replay_buffer


class AtomicCheckpointCallback(CheckpointCallback):
    """CheckpointCallback with atomic writes; keeps only the newest replay buffer (each can be GBs).

    The buffer is written before the model, so a checkpoint zip implies its buffer is complete.
    """

    def _on_training_start(self) -> None:
        # --resume from a save on the grid whose checkpoint the interruption cut short: write it now.
        if (
            self.n_calls > 0
            and self.n_calls % self.save_freq == 0
            and not Path(self._checkpoint_path(extension="zip")).exists()
        ):
            self._on_step()

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            with deferred_interrupts():  # the buffer and its zip land together, or neither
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


class SubtaskEvalCallback(EvalEnvCallback):
    """The training run's evaluation, every ``eval_freq`` callback calls, by the protocol of :mod:`~sb3_helios.training.evaluation`.

    Writes ``evaluations.npz`` in the layout of SB3's ``EvalCallback`` (which rl_zoo3's plot
    scripts read): ``timesteps`` (agent steps), ``results`` (returns), ``ep_lengths`` (env steps)
    and ``successes``, plus ``subtasks``; it is replaced atomically after each evaluation. A new
    best mean return saves ``best_model.zip`` (atomically). Logs ``eval/mean_reward``,
    ``eval/mean_ep_length``, ``eval/success_rate`` and ``eval/subtasks_completed``, as EvalCallback's.

    :param family: the model's load family (how the evaluation env is built).
    :param env_kwargs: the evaluation env (its tasks: an episode succeeds when all are done).
    :param save_path: the run folder (``evaluations.npz``, ``best_model.zip``).
    :param previous: an earlier ``evaluations.npz`` of this run to continue (``--resume``).
    :param eval_freq: callback calls between evaluations (<= 0: none).
    :param deterministic: evaluate the deterministic policy (else the stochastic one).
    :param env_id: the env's id (its domain); None: the default domain's.
    """

    def __init__(
        self,
        family: str,
        env_kwargs: Mapping[str, Any],
        save_path: Path,
        previous: Path | None = None,
        n_eval_episodes: int = 5,
        eval_freq: int = 10_000,
        deterministic: bool = True,
        verbose: int = 1,
        env_id: str | None = None,
    ) -> None:
        super().__init__(family, env_kwargs, n_eval_episodes, verbose, env_id=env_id)
        self.eval_freq, self.deterministic = int(eval_freq), bool(deterministic)
        self.best_model_path = save_path / "best_model.zip"
        self.npz_path = save_path / "evaluations.npz"
        self.best_mean_reward, self.last_mean_reward = -np.inf, -np.inf
        self.evaluations_timesteps: list[int] = []
        self.evaluations_results: list[list[float]] = []
        self.evaluations_length: list[list[int]] = []
        self.evaluations_successes: list[list[bool]] = []
        self.evaluations_subtasks: list[list[int]] = []
        if previous is not None and previous.is_file():
            self._load_previous(previous)

    def _load_previous(self, path: Path) -> None:
        old = read_evaluations_npz(path)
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
        # --resume keeps the run's grid (a run killed at any moment): points after the resumed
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

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._evaluate()
        return True

    def _evaluate(self) -> None:
        result = self.evaluate(self.deterministic)
        self.evaluations_timesteps.append(int(self.num_timesteps))
        self.evaluations_results.append(result.returns.tolist())
        self.evaluations_length.append(result.lengths.tolist())
        self.evaluations_successes.append(result.successes.tolist())
        self.evaluations_subtasks.append(result.subtasks.tolist())
        self._publish()
        mean_reward, mean_length = float(result.returns.mean()), float(result.lengths.mean())
        self.last_mean_reward = mean_reward
        if self.verbose >= 1:
            print(f"Eval num_timesteps={self.num_timesteps}, episode_reward={mean_reward:.2f} +/- {result.returns.std():.2f}")
            print(f"Episode length: {mean_length:.2f} +/- {result.lengths.std():.2f}")
            print(f"Success rate: {100 * result.success_rate:.2f}%, subtasks completed: {result.mean_subtasks:.2f}")
        self.logger.record("eval/mean_reward", mean_reward)
        self.logger.record("eval/mean_ep_length", mean_length)
        self.logger.record("eval/success_rate", result.success_rate)
        self.logger.record("eval/subtasks_completed", result.mean_subtasks)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if mean_reward > self.best_mean_reward:
            if self.verbose >= 1:
                print("New best mean reward!")
            atomic_save_model(self.model, self.best_model_path)
            self.best_mean_reward = mean_reward

    def _publish(self) -> None:
        arrays: dict[str, Any] = dict(
            timesteps=self.evaluations_timesteps,
            results=self.evaluations_results,
            ep_lengths=self.evaluations_length,
            subtasks=self.evaluations_subtasks,
        )
        if self.evaluations_successes:
            arrays["successes"] = self.evaluations_successes
        write_evaluations_npz(self.npz_path, arrays)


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
