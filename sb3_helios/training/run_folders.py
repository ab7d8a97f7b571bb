"""RL Zoo run folders ``<log_folder>/<algo>/<env>_<N>/``: run ids, snapshots to resume from, the run's own settings."""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.utils import get_latest_run_id

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_write_text, from_record, to_record, yaml_safe
from sb3_helios.common.validate import dataset_name
from sb3_helios.data.minari_data import dataset_record
from sb3_helios.priors import prior_record
from sb3_helios.training.hyperparams import int_like, read_yaml
from sb3_helios.training.zips import zip_data, zip_problem

CHECKPOINT_PREFIX = "rl_model"
_CHECKPOINT_RE = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


def latest_run_id(log_path: str | os.PathLike, env_id: str) -> int:
    """Largest N of the ``<env_id>_<N>`` entries in ``log_path`` (0 if none): SB3's ``get_latest_run_id``, as RL Zoo uses."""
    return get_latest_run_id(str(log_path), env_id)


def new_run_dir(log_folder: str | os.PathLike, algo: str, env_id: str) -> Path:
    """Create ``<log_folder>/<algo>/<env_id>_<N+1>`` (retrying if a parallel run took N+1)."""
    log_path = Path(log_folder) / algo
    log_path.mkdir(parents=True, exist_ok=True)
    while True:
        run = log_path / f"{env_id}_{latest_run_id(log_path, env_id) + 1}"
        try:
            run.mkdir()
            return run
        except FileExistsError:
            continue


@dataclass
class Snapshot:
    """A saved model to continue from, with the replay buffer saved alongside (if any)."""

    model_path: Path
    num_timesteps: int
    replay_buffer_path: Path | None


def latest_run_dir(log_folder: str | os.PathLike, algo: str, env_id: str) -> Path | None:
    """The run ``--resume`` continues: the latest ``<log_folder>/<algo>/<env_id>_<N>`` (None if there is none)."""
    log_path = Path(log_folder) / algo
    run_id = latest_run_id(log_path, env_id)
    return log_path / f"{env_id}_{run_id}" if run_id > 0 else None


def final_save_missing(run_dir: Path, env_id: str, num_timesteps: int) -> bool:
    """Whether the run lacks its final save at ``num_timesteps`` agent steps: no intact ``<env>.zip`` that holds them.

    The final save is the last point of the run's grid: a run killed after its last checkpoint,
    before (or during) that save, is at its budget without it, and ``--resume`` makes it.
    """
    final = run_dir / f"{env_id}.zip"
    if not final.is_file() or zip_problem(final) is not None:
        return True
    return int(zip_data(final).get("num_timesteps", 0)) < num_timesteps


def run_end_missing(
    run_dir: Path | None, env_id: str, num_timesteps: int, eval_calls: int, save_calls: int, n_envs: int
) -> bool:
    """Whether a run at its budget (``num_timesteps``) lacks part of its end: its last evaluation, checkpoint or final save."""
    if run_dir is None:
        return False
    return _grid_point_missing(run_dir, num_timesteps, eval_calls, save_calls, n_envs) or final_save_missing(
        run_dir, env_id, num_timesteps
    )


def _grid_point_missing(run_dir: Path | None, num_timesteps: int, eval_calls: int, save_calls: int, n_envs: int) -> bool:
    """Whether the run's evaluation or checkpoint at ``num_timesteps`` (a grid point) is missing: a run
    stopped during that step's callbacks (a kill at any moment), which :class:`SubtaskEvalCallback` and
    :class:`AtomicCheckpointCallback` then make at the start of the resumed training."""
    if run_dir is None or num_timesteps <= 0:
        return False
    calls = num_timesteps // n_envs
    if (
        save_calls > 0
        and calls % save_calls == 0
        and not (run_dir / f"{CHECKPOINT_PREFIX}_{num_timesteps}_steps.zip").is_file()
    ):
        return True
    if eval_calls > 0 and calls % eval_calls == 0:
        npz = run_dir / "evaluations.npz"
        if not npz.is_file():
            return True
        with np.load(npz) as evals:
            return not len(evals["timesteps"]) or int(evals["timesteps"][-1]) < num_timesteps
    return False


def latest_snapshot(run_dir: Path, env_id: str, on_skip: Callable[[str], None] | None = None) -> Snapshot | None:
    """The intact saved model with the most agent steps in ``run_dir``: a checkpoint or ``<env>.zip``.

    A damaged snapshot (truncated, overwritten: :func:`zip_problem`) is passed over for the next
    newest, and ``on_skip`` gets a one-line note of it; if every snapshot is damaged, HeliosError.
    """
    candidates: list[Snapshot] = []
    damaged: list[str] = []
    for child in run_dir.glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        match = _CHECKPOINT_RE.match(child.name)
        if match:
            steps = int(match.group(1))
            buffer = run_dir / f"{CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl"
            candidates.append(Snapshot(child, steps, buffer if buffer.is_file() else None))
    final = run_dir / f"{env_id}.zip"
    if final.is_file():
        # Checked before its step count can be read; the loop below does not check it again.
        problem = zip_problem(final)
        if problem is None:
            steps = int(zip_data(final).get("num_timesteps", 0))
            buffer = run_dir / "replay_buffer.pkl"
            candidates.append(Snapshot(final, steps, buffer if buffer.is_file() else None))
        else:
            damaged.append(f"{final.name} ({problem})")
    chosen = None
    # Of two at the same step (a checkpoint and the save of an interrupt in that step's callbacks),
    # the one with its replay buffer: resuming from it needs no refill.
    for snapshot in sorted(candidates, key=lambda s: (s.num_timesteps, s.replay_buffer_path is not None), reverse=True):
        problem = None if snapshot.model_path == final else zip_problem(snapshot.model_path)
        if problem is None:
            chosen = snapshot
            break
        damaged.append(f"{snapshot.model_path.name} ({problem})")
    if chosen is None and damaged:
        raise HeliosError(
            f"every snapshot in {str(run_dir)!r} is damaged ({'; '.join(damaged)}); start a new run without --resume"
        )
    if damaged and on_skip is not None:
        on_skip(f"warning: skipping damaged snapshot(s) {'; '.join(damaged)} in {str(run_dir)!r}; resuming from "
                f"{chosen.model_path.name} ({chosen.num_timesteps} agent steps) instead")  # fmt: skip
    return chosen


def check_resume_matches(
    save_path: Path,
    saved: Mapping[str, Any],
    config: Mapping[str, Any],
    prior: Any = None,
    seed: int | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    tasks: Sequence[str] | None = None,
    dataset: Any = None,
) -> None:
    """Refuse ``--resume`` settings that differ from the run's own (``args.yml`` / ``config.yml``), as pretrain does."""
    diffs: list[str] = []
    if prior is not None and prior_record(prior) != saved.get("prior"):
        diffs.append(f"--prior {str(prior)!r} (the run's: {saved.get('prior')!r})")
    if seed is not None and int(seed) != saved.get("seed"):
        diffs.append(f"--seed {seed} (the run's: {saved.get('seed')})")
    for key, value in (hyperparams or {}).items():
        if key != "n_timesteps" and yaml_safe(value) != config.get(key):
            diffs.append(f"-params {key}:{value!r} (the run's: {config.get(key)!r})")
    run_env = dict(saved.get("env_kwargs") or {})
    for key, value in (env_kwargs or {}).items():
        given = list(value) if key == "tasks" and isinstance(value, (list, tuple)) else value
        if key == "max_episode_steps":
            given = int_like(value, "max_episode_steps")
        if yaml_safe(given) != run_env.get(key):
            diffs.append(f"--env-kwargs {key}:{value!r} (the run's: {run_env.get(key)!r})")
    if tasks and list(tasks) != run_env.get("tasks"):
        diffs.append(f"--tasks {list(tasks)} (the run's: {run_env.get('tasks')})")
    saved_dataset = saved.get("dataset")  # compared as records, so a literal ~ recorded by older code still matches
    if saved_dataset is not None:
        saved_dataset = dataset_record(saved_dataset)
    if dataset is not None and dataset_record(dataset) != saved_dataset:
        shown = "None" if saved_dataset is None else dataset_name(saved_dataset)
        diffs.append(f"--dataset {dataset_name(dataset)} (the run's: {shown})")
    if diffs:
        raise HeliosError(
            f"--resume continues {str(save_path)!r} with its own settings, but this call gives others: {'; '.join(diffs)}; "
            "drop them (only -n, --device, -P and --verbose may change) or start a new run without --resume"
        )


def _dump_yaml(data: Mapping[str, Any], path: Path) -> None:
    atomic_write_text(yaml.safe_dump(yaml_safe(dict(data)), sort_keys=True), path)


#: The ``args.yml`` entries that hold paths: recorded relative to the file's folder (:func:`write_run_args`).
RUN_ARGS_PATHS = ("prior", "dataset", "log_folder", "config_file", "trained_agent")


def write_run_args(args: Mapping[str, Any], path: str | os.PathLike, *, record_folder: bool = True) -> None:
    """Write a run's ``args.yml``, its paths relative to the file's folder (:func:`~sb3_helios.common.io.record_path`).

    So a run folder (or a bench folder) copied or moved together with its prior still finds it, and one moved
    alone finds it where it was (``written_in``, the folder's absolute path; left out by ``record_folder=False``,
    for a published copy) (:func:`read_run_args`).
    """
    folder = Path(path).parent
    _dump_yaml(to_record(args, RUN_ARGS_PATHS, folder, record_folder=record_folder), Path(path))


def read_run_args(path: str | os.PathLike) -> Any:
    """A run's ``args.yml``, its relative paths made absolute against the file's folder (absolute ones as they are)."""
    saved = read_yaml(path, "run arguments")
    if not isinstance(saved, dict):
        return saved
    return from_record(saved, RUN_ARGS_PATHS, Path(path).parent)
