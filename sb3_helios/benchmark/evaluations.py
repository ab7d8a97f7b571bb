"""The benchmark's learning curves: both policies of a run on its env-step grid, in ``evaluations.csv`` (and ``.npz``).

The evaluation itself is the protocol of :mod:`sb3_helios.training.evaluation` (the same env,
episodes and seeds as ``train``'s and ``evaluate``'s). What the benchmark adds is when and what it
records. :class:`LearningCurveCallback` evaluates the deterministic and the stochastic policy at
every multiple of ``eval_freq`` *env* steps (before training too, and at the budget once training
ends), one row per point and policy, with the run's training wall time; ``train``'s own
:class:`~sb3_helios.training.callbacks.SubtaskEvalCallback` evaluates one policy on the agent-step
grid into ``evaluations.npz``, so the benchmark turns that one off (``eval_freq=-1``) and writes the
run's ``evaluations.npz`` itself, from its CSV rows (:meth:`LearningCurveCallback.write_npz`).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_helios.common.io import atomic_write_csv
from sb3_helios.training.evaluation import (
    EPISODE_KEYS,
    EVAL_SEED,
    MODES,
    TASKS_KEY,
    EvalEnvCallback,
    PolicyEvaluation,
    episode_arrays,
    read_evaluations_npz,
    stack_points,
    write_evaluations_npz,
)

__all__ = [
    "CSV_COLUMNS",
    "EVAL_SEED",
    "MODES",
    "TASK_RATES_CSV",
    "TASK_RATE_COLUMNS",
    "WALL_TIME_ATTR",
    "LearningCurveCallback",
    "curve_row",
    "env_steps_of",
    "read_rows",
    "read_task_rates",
    "task_rates",
    "write_rows",
]  # fmt: skip

CSV_COLUMNS: tuple[str, ...] = ("method", "seed", "env_steps", "mode", "mean_subtasks", "std_subtasks", "success_rate",
                                "episodes", "wall_time_s")  # fmt: skip
#: Model attribute that carries a run's training wall time (s) into every zip it saves.
WALL_TIME_ATTR = "bench_train_wall_s"
#: Suffix of each policy's per-episode arrays in the run's ``evaluations.npz`` (the deterministic ones are SB3's names).
NPZ_SUFFIXES: dict[str, str] = {"deterministic": "", "stochastic": "_stochastic"}


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Evaluation rows of a CSV written by :func:`write_rows` (typed)."""
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as handle:
        for raw in csv.DictReader(handle):
            rows.append({
                "method": raw["method"], "seed": int(raw["seed"]), "env_steps": int(raw["env_steps"]), "mode": raw["mode"],
                "mean_subtasks": float(raw["mean_subtasks"]), "std_subtasks": float(raw["std_subtasks"]),
                "success_rate": float(raw["success_rate"]), "episodes": int(raw["episodes"]),
                "wall_time_s": float(raw["wall_time_s"]),
            })  # fmt: skip
    return rows


def write_rows(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write evaluation rows (the :data:`CSV_COLUMNS`) atomically."""
    atomic_write_csv(rows, path, CSV_COLUMNS)


def curve_row(method: str, seed: int, env_steps: int, result: PolicyEvaluation, wall_time_s: float) -> dict[str, Any]:
    """One row of ``evaluations.csv``: one policy of one run at one point."""
    return {
        "method": method, "seed": int(seed), "env_steps": int(env_steps), "mode": result.mode,
        "mean_subtasks": result.mean_subtasks, "std_subtasks": result.std_subtasks, "success_rate": result.success_rate,
        "episodes": len(result.episodes), "wall_time_s": round(wall_time_s, 3),
    }  # fmt: skip


#: Columns of the benchmark's ``task_rates.csv``: each task's completion rate at each point of each run and policy.
TASK_RATE_COLUMNS: tuple[str, ...] = ("method", "seed", "env_steps", "mode", "task", "rate", "episodes")
#: The bench folder's table of per-task rates (the report writes it).
TASK_RATES_CSV = "task_rates.csv"


def read_task_rates(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``task_rates.csv`` (:data:`TASK_RATE_COLUMNS`, typed; none if there is no file)."""
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [{"method": raw["method"], "seed": int(raw["seed"]), "env_steps": int(raw["env_steps"]), "mode": raw["mode"],
                 "task": raw["task"], "rate": float(raw["rate"]), "episodes": int(raw["episodes"])}
                for raw in csv.DictReader(handle)]  # fmt: skip


def task_rates(npz_path: Path, method: str, seed: int) -> list[dict[str, Any]]:
    """Each task's completion rate (over the point's episodes) at every point of a run's ``evaluations.npz``.

    Points without per-task arrays (evaluated before they existed) are left out; a file without
    them gives no rows.
    """
    arrays = read_evaluations_npz(npz_path)
    names = [str(t) for t in arrays.get("task_names", [])]
    rows = []
    for mode, suffix in NPZ_SUFFIXES.items():
        done = arrays.get(TASKS_KEY + suffix)
        if done is None or not names:
            continue
        for i, point in enumerate(arrays["timesteps"]):
            if done[i].size == 0 or (done[i] < 0).any():
                continue
            for j, task in enumerate(names):
                rows.append({"method": method, "seed": int(seed), "env_steps": int(point), "mode": mode, "task": task,
                             "rate": float(np.mean(done[i][:, j])), "episodes": int(done[i].shape[0])})  # fmt: skip
    return rows


def env_steps_of(model: Any) -> int:
    """Env steps a model has taken: HeliosSAC / FlatPriorSAC count them, a flat SAC's agent steps are env steps."""
    return int(getattr(model, "num_env_steps", model.num_timesteps))


class LearningCurveCallback(EvalEnvCallback):
    """The benchmark's evaluation: deterministic and stochastic policy every ``eval_freq`` env steps.

    Rows go to ``csv_path`` (rewritten atomically after each point). On resume, the rows up to the
    resumed model's env steps are kept, and the wall time continues from the one the model saved
    (:data:`WALL_TIME_ATTR`, kept up to date every step, so a checkpoint or a save on Ctrl-C/SIGTERM
    carries the training time since the last point); a zip without it continues from the last row.

    With ``npz_path``, the run's ``evaluations.npz`` is rebuilt from the rows after each point, in
    the layout of SB3's ``EvalCallback`` (rl_zoo3's plot scripts read it): ``timesteps`` (the env
    steps of the points, also as ``env_steps``) and, for the deterministic policy (what
    EvalCallback evaluates), ``results`` (returns), ``ep_lengths`` (env steps), ``successes`` and
    ``subtasks``, each (points, episodes), and ``tasks_done`` (points, episodes, tasks: 1 where
    the episode completed the task named at that index of ``task_names``, -1 for a point evaluated
    before this array existed); the stochastic policy's as ``results_stochastic``, ...
    The episodes of earlier invocations come from the npz they wrote: a resumed run holds every
    point of its CSV once (a point whose episodes were never saved, from before the npz, is left out).

    :param family: the model's family (:attr:`sb3_helios.methods.MethodSpec.load_family`): how to build its env.
    :param env_kwargs: the evaluation env (tasks, episode length).
    :param eval_freq: env steps between evaluation points.
    :param episodes: episodes per mode and point.
    :param npz_path: the run's ``evaluations.npz`` (None: none).
    :param env_id: the env's id (its domain: the env and its tasks, the order of ``tasks_done``'s last axis).
    :param budget: the run's env-step budget. Its point is evaluated at the end of training, so it
        is the policy of the final zip. When training ends between two grid points (a skill
        method's episodes can end mid-skill, so its skill budget covers slightly fewer env steps),
        that end is evaluated too and labelled with the budget, so every run has a final point.
    """

    def __init__(self, method: str, seed: int, csv_path: Path, family: str, env_kwargs: Mapping[str, Any],
                 eval_freq: int, episodes: int, budget: int | None = None, verbose: int = 0,
                 npz_path: Path | None = None, env_id: str | None = None) -> None:  # fmt: skip
        super().__init__(family, env_kwargs, episodes, verbose, env_id=env_id)
        self.method, self.seed, self.csv_path = method, int(seed), Path(csv_path)
        self.npz_path = None if npz_path is None else Path(npz_path)
        self.episodes: dict[tuple[int, str], dict[str, list]] = {}  # (env steps, mode) -> episode_arrays
        self.budget = None if budget is None else int(budget)
        self.eval_freq = int(eval_freq)
        self.rows: list[dict[str, Any]] = []
        self.next_point = 0
        self._offset = 0.0  # training wall time of earlier invocations
        self._start = 0.0
        self._eval_time = 0.0

    def _init_callback(self) -> None:
        super()._init_callback()
        done = env_steps_of(self.model)
        self.rows = [r for r in read_rows(self.csv_path) if r["env_steps"] <= done]
        self.episodes = self._saved_episodes()
        last = max((r["env_steps"] for r in self.rows), default=-1)
        saved = getattr(self.model, WALL_TIME_ATTR, None)
        self._offset = float(saved) if saved is not None else max((r["wall_time_s"] for r in self.rows), default=0.0)
        self.next_point = (last // self.eval_freq + 1) * self.eval_freq if last >= 0 else 0

    def _on_training_start(self) -> None:
        self._start, self._eval_time = time.perf_counter(), 0.0
        if self.next_point == 0 and env_steps_of(self.model) == 0:
            self._evaluate(0, wall=self._offset)  # nothing trained yet: the clock reads exactly 0

    def _on_step(self) -> bool:
        setattr(self.model, WALL_TIME_ATTR, self.wall_time())
        steps = env_steps_of(self.model)
        point = (steps // self.eval_freq) * self.eval_freq
        # The point at the budget waits for the end of training: SB3 calls this before the step's
        # gradient update, so evaluating here would miss the final zip's last update.
        if steps >= self.next_point and (self.budget is None or point < self.budget):
            self._evaluate(point)
        return True

    def _on_training_end(self) -> None:
        last = max((r["env_steps"] for r in self.rows), default=-1)
        if (
            self._env is not None
            and self.budget is not None
            and last < self.budget < env_steps_of(self.model) + self.eval_freq
        ):
            self._evaluate(self.budget)  # the final policy (the final zip's), on the grid or between two points
        super()._on_training_end()

    def wall_time(self) -> float:
        """Training wall time so far (evaluations excluded), over every invocation of the run."""
        return self._offset + time.perf_counter() - self._start - self._eval_time

    def evaluate_final_point(self) -> None:
        """Evaluate the model at the budget with the wall time it saved (a finished run whose curve lacks its last point)."""
        if self.budget is None:
            raise ValueError("the final point needs the run's budget")
        self._evaluate(self.budget, wall=self._offset)

    def _evaluate(self, point: int, wall: float | None = None) -> None:
        t0 = time.perf_counter()
        wall = self.wall_time() if wall is None else wall
        for mode in MODES:
            result = self.evaluate(deterministic=mode == "deterministic")
            self.rows.append(curve_row(self.method, self.seed, point, result, wall))
            self.episodes[(point, mode)] = episode_arrays(result, self.tasks)
            self.logger.record(f"bench/{mode}_subtasks", result.mean_subtasks)
        write_rows(self.rows, self.csv_path)
        self.write_npz()
        self.next_point = point + self.eval_freq
        self._eval_time += time.perf_counter() - t0
        if self.verbose >= 1:
            det, sto = self.rows[-2]["mean_subtasks"], self.rows[-1]["mean_subtasks"]
            print(f"[bench] {self.method} seed {self.seed} @ {point} env steps: subtasks {det:.2f} (deterministic), "
                  f"{sto:.2f} (stochastic)")  # fmt: skip

    def _saved_episodes(self) -> dict[tuple[int, str], dict[str, list]]:
        """The episodes of the points of :attr:`rows` in the run's ``evaluations.npz`` (earlier invocations)."""
        old = read_evaluations_npz(self.npz_path)
        kept = {(r["env_steps"], r["mode"]) for r in self.rows}
        episodes = {}
        for i, point in enumerate(old.get("timesteps", [])):
            for mode, suffix in NPZ_SUFFIXES.items():
                if (int(point), mode) in kept and all(key + suffix in old for key in EPISODE_KEYS):
                    episodes[(int(point), mode)] = {key: old[key + suffix][i].tolist() for key in EPISODE_KEYS}
                    if TASKS_KEY + suffix in old and [str(t) for t in old.get("task_names", [])] == self.tasks:
                        episodes[(int(point), mode)][TASKS_KEY] = old[TASKS_KEY + suffix][i].tolist()
        return episodes

    def write_npz(self) -> None:
        """Rebuild the run's ``evaluations.npz`` from :attr:`rows`: each point once, in their order (a no-op without ``npz_path``)."""
        if self.npz_path is None:
            return
        points = [p for p in dict.fromkeys(r["env_steps"] for r in self.rows) if all((p, m) in self.episodes for m in MODES)]
        arrays: dict[str, Any] = {"timesteps": points, "env_steps": points, "task_names": np.array(self.tasks)}
        for mode, suffix in NPZ_SUFFIXES.items():
            arrays.update(stack_points([self.episodes[(p, mode)] for p in points], suffix, len(self.tasks)))
        write_evaluations_npz(self.npz_path, arrays)
