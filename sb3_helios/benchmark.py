"""The learning benchmark (issue #5): methods x seeds x env-step budget on FrankaKitchen-v1, one protocol for all.

Each method is trained by :func:`sb3_helios.train.train` (its ``zoo_configs/<method>.yml``) with
the priors it needs pretrained first, once per benchmark with seed 0 (``helios``: config
``kitchen``; ``spirl``: config ``spirl``, also the decoder of ``ssp``, the skill-space policy
without a prior of the SPIRL paper; ``flat_prior``: config ``flat_prior``), or given. Every run
is evaluated by the same callback every ``eval_freq`` env steps (and before training): the
deterministic AND the stochastic policy, ``eval_episodes`` episodes each, episode i seeded
``EVAL_SEED + i`` for every method, seed and evaluation point, with the torch RNG of training
untouched. An evaluation point is recorded at its grid value ``k * eval_freq`` (a skill agent
crosses it by less than one skill). If training ends between two grid points (a skill agent's
skill budget can cover slightly fewer env steps than the budget, as episodes cut skills short),
the final policy is evaluated too and recorded at the budget; a finished run from before this
rule gets that point from its final zip on the next invocation. The report's table and figure
hold finished runs only; the others are listed as in progress.

Runs go to a backend (:mod:`sb3_helios.backends`: worker processes, Ray tasks or Slurm jobs),
which decides where each resumable :func:`execute_run` executes. A run whose final zip holds its
budget is not redone; any other run with a snapshot (a checkpoint, or the zip saved on Ctrl-C)
resumes through ``train(resume=True)`` with its replay buffer; a run without one starts over.
Layout of the bench folder::

    bench.yml                     the settings results depend on (checked on every invocation)
    priors/<prior>/               pretraining runs (skill_model.pt or flat_prior.pt, metrics.csv)
    runs/<method>/seed_<k>/       train()'s log folder (<method>/FrankaKitchen-v1_1/...) and the
                                  run's evaluations.csv
    logs/                         one log per pretraining and per run (appended on resume)
    phase1/                       each prior's metrics.csv, phase1.png (loss and DPM clusters)
    evaluations.csv, learning_curves.png, performance_profile.png, results.md
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import io
import math
import os
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from sb3_helios import bench_stats
from sb3_helios.bench_stats import gap_table, method_gaps
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import (
    atomic_path,
    atomic_write_text,
    exit_if_orphaned,
    yaml_safe,
)
from sb3_helios.common.validate import check_device, check_env_kwargs, check_output_dir
from sb3_helios.data.collect import DEFAULT_DATASET_ID
from sb3_helios.envs.kitchen import DEFAULT_TASKS, KITCHEN_ENV_ID
from sb3_helios.methods import METHODS as METHOD_SPECS
from sb3_helios.methods import PRIORS as PRIOR_SPECS
from sb3_helios.methods import method_names
from sb3_helios.train import (
    CHECKPOINT_PREFIX,
    check_refill,
    default_env_kwargs,
    check_hyperparam_values,
    int_like,
    latest_snapshot,
    load_hyperparams,
    parse_value,
    read_yaml,
    valid_hyperparam_keys,
    zip_data,
)

# The methods and priors, from the registry (:mod:`sb3_helios.methods`). SSP runs in the skill
# space of the SPIRL model (single-Gaussian prior, no DPM) without using its prior network.
METHODS: tuple[str, ...] = method_names()
#: The prior each method trains with (None: none).
PRIOR_OF: dict[str, str | None] = {name: spec.prior for name, spec in METHOD_SPECS.items()}
PRIORS: tuple[str, ...] = tuple(PRIOR_SPECS)
#: The packaged pretraining config of each prior and the artifact it writes.
PRIOR_CONFIGS: dict[str, str] = {name: spec.config for name, spec in PRIOR_SPECS.items()}
PRIOR_FILES: dict[str, str] = {name: spec.artifact for name, spec in PRIOR_SPECS.items()}
#: Pretraining config sections (``--pretrain-params`` keys start with one, or with a prior name).
PRETRAIN_SECTIONS: tuple[str, ...] = ("data", "net", "optim", "loss", "dpm", "plots")
#: The paper's Franka Kitchen figures (average subtasks of 4 at 1.5 M env steps, 5 seeds).
PAPER_RESULTS: dict[str, str] = {name: spec.paper_result for name, spec in METHOD_SPECS.items()}
PAPER_BUDGET = 1_500_000
#: Episode length of the paper, SPIRL and FrankaKitchen-v1.
PAPER_EPISODE_STEPS = 280
DEFAULT_DATASET = DEFAULT_DATASET_ID
DEFAULT_OUT = Path("bench") / "results" / "learning"
DEFAULT_BUDGET = PAPER_BUDGET
DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_CHECKPOINT_FREQ = 100_000
#: The benchmark's kitchen: the paper's and the env's own 280-step episodes (the results before
#: the 280-paced play data ran 450, ``bench/results/learning*/``). ``env_kwargs`` entries override it.
BENCH_ENV_KWARGS: dict[str, Any] = {"max_episode_steps": 280}
#: Episode i of every evaluation is seeded EVAL_SEED + i (away from the training seeds).
EVAL_SEED = 1_000_000
MODES: tuple[str, ...] = ("deterministic", "stochastic")
CSV_COLUMNS: tuple[str, ...] = ("method", "seed", "env_steps", "mode", "mean_subtasks", "std_subtasks", "success_rate",
                                "episodes", "wall_time_s")  # fmt: skip
RUN_CSV = "evaluations.csv"
#: The report's "late" column averages each seed's last this many evaluation points (100 k env steps at the default grid).
LATE_POINTS = 5
SETTINGS_NAME = "bench.yml"
#: Settings the recorded results depend on: a second invocation must repeat them.
_FIXED_SETTINGS = ("dataset", "tasks", "eval_tasks", "env_kwargs", "eval_freq", "eval_episodes", "hyperparams",
                   "pretrain_epochs", "pretrain_overrides", "priors")  # fmt: skip


# --------------------------------------------------------------------------- inputs
def bench_env_kwargs(env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The benchmark's kitchen kwargs: :data:`BENCH_ENV_KWARGS` updated by ``env_kwargs``."""
    return {**BENCH_ENV_KWARGS, **(env_kwargs or {})}


def parse_method_params(items: Sequence[str] | None, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``-params`` of the benchmark: ``KEY:VALUE`` for every method, ``METHOD.KEY:VALUE`` for one; checked per method."""
    per_method: dict[str, dict[str, Any]] = {m: {} for m in methods if m in METHODS}  # others: refused later
    shared: dict[str, Any] = {}
    scoped: list[tuple[str, str, Any]] = []
    for item in items or ():
        key, sep, value = str(item).partition(":")
        if not sep or not key:
            raise HeliosError(f"-params expects [METHOD.]KEY:VALUE pairs (e.g. batch_size:64 or bc.bc_epochs:10); got {item!r}")
        method, dot, name = key.strip().rpartition(".")
        if dot and method not in METHODS:
            raise HeliosError(f"-params {key}: unknown method {method!r}; choose one of: {', '.join(METHODS)}")
        if dot:
            scoped.append((method, name, parse_value(value.strip())))
        else:
            shared[name] = parse_value(value.strip())
    for values in per_method.values():
        values.update(shared)
    for method, name, value in scoped:  # a method's own value wins over a shared one
        if method in per_method:
            per_method[method][name] = value
    for method, values in per_method.items():
        valid = set(valid_hyperparam_keys(method)) - {"n_timesteps"}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise HeliosError(
                f"-params {unknown} not valid for {method} (the budget is -n); prefix a key meant for one method "
                f"with its name (e.g. bc.bc_epochs:10); valid keys of {method}: {', '.join(sorted(valid))}"
            )
    return per_method


def parse_pretrain_params(items: Sequence[str] | None) -> dict[str, Any]:
    """``--pretrain-params`` ``SECTION.KEY:VALUE`` (every prior) or ``PRIOR.SECTION.KEY:VALUE`` (one) as nested dicts."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = str(item).partition(":")
        parts = key.strip().split(".")
        ok = sep and (
            (len(parts) == 2 and parts[0] in PRETRAIN_SECTIONS)
            or (len(parts) == 3 and parts[0] in PRIORS and parts[1] in PRETRAIN_SECTIONS)
        )
        if not ok:
            raise HeliosError(
                f"--pretrain-params expects [PRIOR.]SECTION.KEY:VALUE (sections {', '.join(PRETRAIN_SECTIONS)}; priors "
                f"{', '.join(PRIORS)}), e.g. optim.batch_size:64 or helios.dpm.gamma0:2; got {item!r}"
            )
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = parse_value(value.strip())
    return out


def prior_overrides(pretrain_overrides: Mapping[str, Any] | None, prior: str) -> dict[str, Any]:
    """The config sections for ``prior``: the shared sections, then its own (``{prior: {...}}``) on top."""
    shared = {k: dict(v) for k, v in (pretrain_overrides or {}).items() if k in PRETRAIN_SECTIONS}
    for section, values in dict((pretrain_overrides or {}).get(prior) or {}).items():
        shared.setdefault(section, {}).update(values)
    return shared


# --------------------------------------------------------------------------- the evaluation protocol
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
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row[k] for k in CSV_COLUMNS})
    atomic_write_text(buffer.getvalue(), path)


def env_steps_of(model: Any) -> int:
    """Env steps a model has taken: HeliosSAC / FlatPriorSAC count them, a flat SAC's agent steps are env steps."""
    return int(getattr(model, "num_env_steps", model.num_timesteps))


#: Model attribute that carries a run's training wall time (s) into every zip it saves.
WALL_TIME_ATTR = "bench_train_wall_s"


class LearningCurveCallback(BaseCallback):
    """The benchmark's evaluation: deterministic and stochastic policy every ``eval_freq`` env steps.

    Rows go to ``csv_path`` (rewritten atomically after each point). On resume, the rows up to the
    resumed model's env steps are kept, and the wall time continues from the one the model saved
    (:data:`WALL_TIME_ATTR`, kept up to date every step, so a checkpoint or a save on Ctrl-C/SIGTERM
    carries the training time since the last point); a zip without it continues from the last row.

    :param family: the model's family (:attr:`sb3_helios.methods.MethodSpec.load_family`): how to build its env.
    :param env_kwargs: the evaluation env (tasks, episode length).
    :param eval_freq: env steps between evaluation points.
    :param episodes: episodes per mode and point.
    :param budget: the run's env-step budget. Its point is evaluated at the end of training, so it
        is the policy of the final zip. When training ends between two grid points (a skill
        method's episodes can end mid-skill, so its skill budget covers slightly fewer env steps),
        that end is evaluated too and labelled with the budget, so every run has a final point.
    """

    def __init__(self, method: str, seed: int, csv_path: Path, family: str, env_kwargs: Mapping[str, Any],
                 eval_freq: int, episodes: int, budget: int | None = None, verbose: int = 0) -> None:  # fmt: skip
        super().__init__(verbose)
        self.method, self.seed, self.csv_path, self.family = method, int(seed), Path(csv_path), family
        self.budget = None if budget is None else int(budget)
        self.env_kwargs = dict(env_kwargs)
        self.eval_freq, self.episodes = int(eval_freq), int(episodes)
        self.rows: list[dict[str, Any]] = []
        self.next_point = 0
        self._env: Any = None
        self._offset = 0.0  # training wall time of earlier invocations
        self._start = 0.0
        self._eval_time = 0.0

    def _init_callback(self) -> None:
        from sb3_helios.evaluate import make_eval_env

        self._env = make_eval_env(self.model, self.family, self.env_kwargs)
        done = env_steps_of(self.model)
        self.rows = [r for r in read_rows(self.csv_path) if r["env_steps"] <= done]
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
        if self._env is not None and self.budget is not None and last < self.budget < env_steps_of(self.model) + self.eval_freq:
            self._evaluate(self.budget)  # the final policy (the final zip's), on the grid or between two points
        if self._env is not None:
            self._env.close()
            self._env = None

    def wall_time(self) -> float:
        """Training wall time so far (evaluations excluded), over every invocation of the run."""
        return self._offset + time.perf_counter() - self._start - self._eval_time

    def _evaluate(self, point: int, wall: float | None = None) -> None:
        from sb3_helios.evaluate import run_episode

        t0 = time.perf_counter()
        wall = self.wall_time() if wall is None else wall
        n_tasks = len(self.env_kwargs["tasks"])
        devices = [self.model.device] if self.model.device.type == "cuda" else []
        # Stochastic actions draw from torch's RNG: fork it so evaluating does not change training.
        with torch.random.fork_rng(devices=devices):
            for mode in MODES:
                results = [run_episode(self.model, self._env, EVAL_SEED + i, mode == "deterministic", None)
                           for i in range(self.episodes)]  # fmt: skip
                subtasks = np.array([len(r.tasks_completed) for r in results], dtype=np.float64)
                self.rows.append({
                    "method": self.method, "seed": self.seed, "env_steps": int(point), "mode": mode,
                    "mean_subtasks": float(subtasks.mean()), "std_subtasks": float(subtasks.std()),
                    "success_rate": float(np.mean(subtasks >= n_tasks)), "episodes": self.episodes,
                    "wall_time_s": round(wall, 3),
                })  # fmt: skip
                self.logger.record(f"bench/{mode}_subtasks", float(subtasks.mean()))
        write_rows(self.rows, self.csv_path)
        self.next_point = point + self.eval_freq
        self._eval_time += time.perf_counter() - t0
        if self.verbose >= 1:
            det, sto = self.rows[-2]["mean_subtasks"], self.rows[-1]["mean_subtasks"]
            print(f"[bench] {self.method} seed {self.seed} @ {point} env steps: subtasks {det:.2f} (deterministic), "
                  f"{sto:.2f} (stochastic)")  # fmt: skip


# --------------------------------------------------------------------------- jobs (worker processes)
@dataclass
class RunSpec:
    """One training run of the benchmark (plain data: it crosses to a worker process)."""

    method: str
    seed: int
    n_timesteps: int
    folder: str  # runs/<method>/seed_<k>: train()'s log folder and the run's evaluations.csv
    log_path: str
    prior: str | None
    dataset: str | None
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any]  # training env (tasks included)
    eval_env_kwargs: dict[str, Any]
    eval_freq: int
    eval_episodes: int
    checkpoint_freq: int
    save_replay_buffer: bool
    keep_replay_buffers: bool
    keep_checkpoints: bool
    device: str
    num_threads: int
    verbose: int
    refill: str = "policy"  # how an extension without its replay buffer refills it (train()'s ``refill``)

    @property
    def run_dir(self) -> Path:
        return run_dir_of(self.folder, self.method)

    @property
    def csv_path(self) -> Path:
        return Path(self.folder) / RUN_CSV


@dataclass
class RunOutcome:
    """What became of one run in this invocation."""

    method: str
    seed: int
    # "done" (finished earlier), "trained", "resumed", "final point evaluated" (finished earlier; its curve
    # lacked the budget point), "failed", "skipped" (its prior failed)
    status: str
    log_path: str
    error: str | None = None
    elapsed_s: float = 0.0


def run_dir_of(folder: str | os.PathLike, method: str) -> Path:
    """train()'s run folder inside a benchmark run's log folder ``runs/<method>/seed_<k>``."""
    return Path(folder) / method / f"{KITCHEN_ENV_ID}_1"


def final_zip_steps(run_dir: Path) -> int | None:
    """Agent steps held by the run's final zip (``None`` without one)."""
    final = run_dir / f"{KITCHEN_ENV_ID}.zip"
    return int(zip_data(final).get("num_timesteps", 0)) if final.is_file() else None


def run_state(spec: RunSpec) -> str:
    """``'done'`` (the final zip holds the budget), ``'resume'`` (a snapshot to continue) or ``'new'``."""
    run_dir = spec.run_dir
    args_path = run_dir / KITCHEN_ENV_ID / "args.yml"
    if not args_path.is_file():
        return "new"
    try:
        args = read_yaml(args_path, "run arguments")
        horizon = int(args.get("skill_horizon", 1))
        try:
            steps = final_zip_steps(run_dir)
        except HeliosError:  # a damaged final zip: resume from the newest intact checkpoint
            steps = None
        if steps is not None and steps >= spec.n_timesteps // horizon:
            return "done"
        return "resume" if latest_snapshot(run_dir, KITCHEN_ENV_ID) is not None else "new"
    except (HeliosError, AttributeError, TypeError, ValueError):
        return "new"  # a damaged run folder: start it over


def curve_callback(spec: RunSpec) -> LearningCurveCallback:
    """The run's evaluation callback (its curve goes to ``spec.csv_path``)."""
    return LearningCurveCallback(spec.method, spec.seed, spec.csv_path, METHOD_SPECS[spec.method].load_family, spec.eval_env_kwargs,
                                 spec.eval_freq, spec.eval_episodes, budget=spec.n_timesteps, verbose=1)  # fmt: skip


def lacks_final_point(spec: RunSpec) -> bool:
    """A finished run whose curve stops short of its budget (trained before the end of training was evaluated)."""
    rows = read_rows(spec.csv_path)
    return bool(rows) and max(r["env_steps"] for r in rows) < spec.n_timesteps


def evaluate_final_point(spec: RunSpec) -> None:
    """Evaluate a finished run's final zip at its budget, as :class:`LearningCurveCallback` does at the end of training.

    The point gets the wall time the zip saved (:data:`WALL_TIME_ATTR`); a zip from before it was
    saved keeps the run's last recorded wall time (the training time after it was not measured).
    """
    from stable_baselines3.common.logger import configure

    from sb3_helios.evaluate import load_for_evaluation

    model, _ = load_for_evaluation(spec.run_dir / f"{KITCHEN_ENV_ID}.zip", algo=spec.method, device=spec.device)
    model.set_logger(configure(None, []))
    callback = curve_callback(spec)
    callback.init_callback(model)
    try:
        callback._evaluate(spec.n_timesteps, wall=callback._offset)
    finally:
        callback._env.close()


@contextlib.contextmanager
def _logging_to(path: str) -> Iterator[None]:
    """stdout and stderr of this process appended to ``path`` inside the block."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", buffering=1) as handle, contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
        yield


def _stamp() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


_STOPPING = False  # set in a worker process once a job of it was interrupted


@contextlib.contextmanager
def _stop_worker_on_interrupt(what: str) -> Iterator[None]:
    """Refuse the job if this worker was interrupted before; mark the worker interrupted if this job is.

    The pool queues a job ahead of each busy worker, which ``cancel_futures`` cannot take back, so
    a worker whose run was saved on ``kill`` would start the queued run next and the bench would
    not stop. Here that job ends at once, before it writes anything.
    """
    global _STOPPING
    if _STOPPING:
        raise KeyboardInterrupt(f"{what}: not started, the benchmark is stopping")
    try:
        yield
    except KeyboardInterrupt:
        _STOPPING = True
        raise


def execute_run(spec: RunSpec) -> RunOutcome:
    """Train (or resume) one run with the evaluation callback; its output goes to ``spec.log_path``."""
    with _stop_worker_on_interrupt(f"{spec.method} seed {spec.seed}"):
        return _execute_run(spec)


def _execute_run(spec: RunSpec) -> RunOutcome:
    from sb3_helios.train import train

    start = time.perf_counter()
    state = run_state(spec)
    if state == "done" and not lacks_final_point(spec):
        return RunOutcome(spec.method, spec.seed, "done", spec.log_path)
    if spec.num_threads > 0:
        torch.set_num_threads(spec.num_threads)
    with _logging_to(spec.log_path):
        if state == "done":
            print(f"=== {_stamp()} {spec.method} seed {spec.seed}: finished earlier; evaluating its final zip "
                  f"at the budget, {spec.n_timesteps} env steps", flush=True)  # fmt: skip
            try:
                evaluate_final_point(spec)
            except Exception as exc:  # recorded like a failed run
                import traceback

                traceback.print_exc()
                return RunOutcome(spec.method, spec.seed, "failed", spec.log_path, f"{type(exc).__name__}: {exc}",
                                  time.perf_counter() - start)  # fmt: skip
            return RunOutcome(spec.method, spec.seed, "final point evaluated", spec.log_path,
                              elapsed_s=time.perf_counter() - start)  # fmt: skip
        print(f"=== {_stamp()} {spec.method} seed {spec.seed}: {'resuming' if state == 'resume' else 'new run'} "
              f"to {spec.n_timesteps} env steps", flush=True)  # fmt: skip
        if state == "new":
            shutil.rmtree(Path(spec.folder) / spec.method, ignore_errors=True)
            spec.csv_path.unlink(missing_ok=True)
        callback = curve_callback(spec)
        try:
            train(
                algo=spec.method, env_id=KITCHEN_ENV_ID, prior=spec.prior, n_timesteps=spec.n_timesteps, seed=spec.seed,
                hyperparams=spec.hyperparams, eval_freq=-1, eval_episodes=spec.eval_episodes,
                save_freq=spec.checkpoint_freq, log_folder=spec.folder, device=spec.device,
                env_kwargs=spec.env_kwargs, save_replay_buffer=spec.save_replay_buffer, resume=state == "resume",
                verbose=spec.verbose, callback=callback, dataset=spec.dataset, refill=spec.refill,
            )  # fmt: skip
        except KeyboardInterrupt:  # train() saved the run (Ctrl-C, or SIGTERM from the parent or its death)
            exit_if_orphaned()
            raise
        except Exception as exc:  # recorded: one failed run must not stop the others
            import traceback

            traceback.print_exc()
            return RunOutcome(spec.method, spec.seed, "failed", spec.log_path, f"{type(exc).__name__}: {exc}",
                              time.perf_counter() - start)  # fmt: skip
        _tidy_finished(spec)
        print(f"=== {_stamp()} finished", flush=True)
    return RunOutcome(spec.method, spec.seed, "resumed" if state == "resume" else "trained", spec.log_path,
                      elapsed_s=time.perf_counter() - start)  # fmt: skip


def _tidy_finished(spec: RunSpec) -> None:
    """Drop a finished run's intermediate checkpoints and replay buffers (each can be GBs) unless asked to keep them."""
    run_dir = spec.run_dir
    if not spec.keep_checkpoints:
        for path in run_dir.glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
            path.unlink(missing_ok=True)
    if not spec.keep_replay_buffers:
        for path in [*run_dir.glob(f"{CHECKPOINT_PREFIX}_replay_buffer_*_steps.pkl"), run_dir / "replay_buffer.pkl"]:
            path.unlink(missing_ok=True)


@dataclass
class PretrainSpec:
    """One prior to pretrain (seed 0), cached in ``folder``."""

    prior: str
    dataset: str
    folder: str
    log_path: str
    epochs: int | None
    overrides: dict[str, Any]
    device: str
    num_threads: int

    @property
    def artifact(self) -> Path:
        return Path(self.folder) / PRIOR_FILES[self.prior]


def execute_pretrain(spec: PretrainSpec) -> str:
    """Pretrain ``spec.prior`` unless its artifact exists (an interrupted skill-model run resumes); returns the artifact."""
    with _stop_worker_on_interrupt(f"pretraining {spec.prior}"):
        return _execute_pretrain(spec)


def _execute_pretrain(spec: PretrainSpec) -> str:
    if spec.artifact.is_file():
        return str(spec.artifact)
    if spec.num_threads > 0:
        torch.set_num_threads(spec.num_threads)
    folder = Path(spec.folder)
    with _logging_to(spec.log_path):
        print(f"=== {_stamp()} pretraining the {spec.prior} prior (config {PRIOR_CONFIGS[spec.prior]})", flush=True)
        if PRIOR_SPECS[spec.prior].kind == "flat":
            from sb3_helios.baselines import pretrain_flat_prior

            folder.mkdir(parents=True, exist_ok=True)
            prior = pretrain_flat_prior(spec.dataset, spec.artifact, config=PRIOR_CONFIGS[spec.prior], epochs=spec.epochs,
                                        seed=0, device=spec.device, overrides=spec.overrides)  # fmt: skip
            _write_csv(prior.metadata["metrics"], folder / "metrics.csv")
        else:
            from sb3_helios.skills.pretrain import CHECKPOINT_NAME, load_config, pretrain

            config = load_config(PRIOR_CONFIGS[spec.prior], spec.overrides)
            resume = (folder / CHECKPOINT_NAME).is_file()
            pretrain(spec.dataset, folder, config=config, epochs=spec.epochs, seed=None if resume else 0,
                     device=spec.device, resume=resume, force=not resume, progress=False)  # fmt: skip
        print(f"=== {_stamp()} wrote {spec.artifact}", flush=True)
    return str(spec.artifact)


def _write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(buffer.getvalue(), path)


# --------------------------------------------------------------------------- the benchmark
@dataclass
class BenchResult:
    """Where the benchmark wrote and what happened to each run."""

    out_dir: Path
    evaluations_csv: Path
    learning_curves: Path
    results_md: Path
    phase1_plot: Path | None
    runs: list[RunOutcome] = field(default_factory=list)
    priors: dict[str, str] = field(default_factory=dict)

    @property
    def failed(self) -> list[RunOutcome]:
        return [r for r in self.runs if r.status in ("failed", "skipped")]


def has_results(out: Path) -> bool:
    """Whether the bench folder holds anything made with its recorded settings: a run or a (partial) prior."""
    runs = out / "runs"
    if runs.is_dir() and (any(runs.glob(f"*/seed_*/{RUN_CSV}")) or any(runs.glob(f"*/seed_*/*/{KITCHEN_ENV_ID}_*/{KITCHEN_ENV_ID}/args.yml"))):
        return True
    priors = out / "priors"
    return priors.is_dir() and any(any(priors.glob(f"*/{name}")) for name in ("checkpoint.pt", *set(PRIOR_FILES.values())))


def check_settings(out: Path, settings: dict[str, Any]) -> None:
    """Refuse settings that differ from those of the results already in ``out``; then record them.

    The run list and the budget may change; hyperparameters are compared for the methods both
    invocations run (a method added later brings its own).
    """
    path = out / SETTINGS_NAME
    record = dict(settings)
    # Settings of a call that made nothing (it failed before any run or prior started) bind no one.
    if path.is_file() and has_results(out):
        old = read_yaml(path, "benchmark settings")
        old = old if isinstance(old, dict) else {}
        changed = [k for k in _FIXED_SETTINGS if k != "hyperparams" and old.get(k) != settings.get(k)]
        old_hp, new_hp = dict(old.get("hyperparams") or {}), dict(settings.get("hyperparams") or {})
        changed += [f"hyperparams of {m}" for m in new_hp if m in old_hp and old_hp[m] != new_hp[m]]
        if changed:
            diff = "; ".join(
                f"{k}: {old.get(k)!r} -> {settings.get(k)!r}" if not k.startswith("hyperparams of ")
                else f"{k}: {old_hp[k[15:]]!r} -> {new_hp[k[15:]]!r}" for k in changed
            )  # fmt: skip
            raise HeliosError(
                f"bench folder {str(out)!r} holds results made with other settings ({diff}); repeat them, or pass another --out"
            )
        record["hyperparams"] = {**old_hp, **new_hp}
        record["methods"] = list(dict.fromkeys([*(old.get("methods") or []), *settings["methods"]]))
        record["seeds"] = sorted({*(old.get("seeds") or []), *settings["seeds"]})
    atomic_write_text(yaml.safe_dump(yaml_safe(record), sort_keys=False), path)


def run_learning_benchmark(
    out_dir: str | os.PathLike = DEFAULT_OUT,
    methods: Sequence[str] = METHODS,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    n_timesteps: int = DEFAULT_BUDGET,
    dataset: str | os.PathLike = DEFAULT_DATASET,
    workers: int = 2,
    pretrain_epochs: int | None = None,
    pretrain_overrides: Mapping[str, Any] | None = None,
    priors: Mapping[str, str | os.PathLike] | None = None,
    eval_freq: int = DEFAULT_EVAL_FREQ,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    tasks: Sequence[str] | None = None,
    eval_tasks: Sequence[str] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    checkpoint_freq: int = DEFAULT_CHECKPOINT_FREQ,
    save_replay_buffer: bool = True,
    keep_replay_buffers: bool = False,
    keep_checkpoints: bool = False,
    device: str = "auto",
    num_threads: int = 1,
    report_only: bool = False,
    refill: str = "policy",
    verbose: int = 1,
    backend: str = "local",
    backend_options: Mapping[str, Any] | None = None,
) -> BenchResult:
    """Run (or continue) the learning benchmark in ``out_dir`` and write its report; see the module docstring.

    :param methods: of :data:`METHODS`.
    :param seeds: training seeds (one run per method and seed).
    :param n_timesteps: env-step budget of each run (a larger one on a later call extends
        finished runs: they resume from their final zip, with an empty replay buffer unless
        ``keep_replay_buffers``, which a warm-up of ``learning_starts`` env steps refills before
        training resumes, with ``refill``'s actions; see :func:`sb3_helios.train.defer_training_to_refill`).
    :param dataset: Minari id or dataset directory for the pretraining and BC.
    :param workers: parallel worker processes (``local``), or runs at a time on a local Ray instance.
    :param pretrain_epochs: epochs of every pretraining (None: the configs' 100).
    :param pretrain_overrides: pretraining config sections for every prior (``{"optim": {...}}``)
        and/or for one (``{"helios": {"dpm": {...}}}``).
    :param priors: artifacts to use instead of pretraining: ``{"helios": path, "spirl": path,
        "flat_prior": path}``.
    :param eval_freq: env steps between evaluation points; ``eval_episodes`` episodes per mode.
    :param tasks: training tasks (default: the four of the paper); ``eval_tasks`` those the
        policies are evaluated on (default: ``tasks``; another list gives a zero-shot transfer).
    :param env_kwargs: kitchen kwargs of training and evaluation, over :data:`BENCH_ENV_KWARGS`
        (the env's own 280-step episodes, as the paper).
    :param hyperparams: ``{method: {key: value}}`` overrides of the methods' zoo configs.
    :param checkpoint_freq: env steps between checkpoints (what an interrupted run resumes from).
    :param save_replay_buffer: save the replay buffer with each checkpoint (a faithful resume).
    :param keep_checkpoints: keep a finished run's intermediate checkpoints.
    :param report_only: write the report from the runs on disk; train nothing.
    :param backend: where the runs execute, a name of :data:`sb3_helios.backends.BACKENDS`:
        ``local`` (worker processes), ``ray`` (Ray tasks), ``slurm`` (Slurm jobs via submitit).
    :param backend_options: the backend's own options (``{"address": "auto", "num_cpus": 2}`` for
        ``ray``; ``{"partition": "gpu", "time": 600}`` for ``slurm``; see each backend class).
    """
    out = Path(out_dir)
    methods = list(dict.fromkeys(methods))
    seeds = [int(s) for s in dict.fromkeys(seeds)]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise HeliosError(f"unknown method(s) {unknown}; choose from: {', '.join(METHODS)}")
    if not seeds or min(seeds) < 0:
        raise HeliosError(f"--seeds must be one or more integers >= 0; got {seeds}")
    n_timesteps = int_like(n_timesteps, "-n")
    for name, value, low in (("-n", n_timesteps, 1), ("--workers", workers, 1), ("--eval-freq", eval_freq, 1),
                             ("--eval-episodes", eval_episodes, 1)):  # fmt: skip
        if int(value) < low:
            raise HeliosError(f"{name} must be >= {low}; got {value}")
    check_refill(refill)
    if pretrain_epochs is not None and int(pretrain_epochs) < 1:
        raise HeliosError(f"--pretrain-epochs must be >= 1; got {pretrain_epochs}")
    given = {k: str(Path(v).resolve()) for k, v in (priors or {}).items() if v is not None}
    for name, path in given.items():
        if name not in PRIORS:
            raise HeliosError(f"unknown prior {name!r}; priors are: {', '.join(PRIORS)}")
        if not Path(path).is_file():
            raise HeliosError(f"the given {name} prior {path!r} does not exist")
    # The shared validation path (sb3_helios.common.validate): every input, before bench.yml or any
    # folder is written, so a refused call leaves nothing that a later call would have to repeat.
    runner = None
    if not report_only:
        check_output_dir(out, "--out")
        from sb3_helios.backends import make_backend

        options = dict(backend_options or {})
        if backend in ("local", "ray"):
            options.setdefault("workers", int(workers))
        runner = make_backend(backend, **options)
    device = check_device(device)
    for name, path in given.items():
        check_given_prior(name, path)
    env_kwargs = bench_env_kwargs(check_env_kwargs(env_kwargs))
    train_kwargs = default_env_kwargs(tasks, env_kwargs)
    eval_kwargs = default_env_kwargs(eval_tasks or train_kwargs["tasks"], env_kwargs)
    per_method = {m: dict((hyperparams or {}).get(m) or {}) for m in methods}
    for method, values in per_method.items():
        bad = sorted(set(values) - (set(valid_hyperparam_keys(method)) - {"n_timesteps"}))
        if bad:
            raise HeliosError(f"hyperparameter(s) {bad} are not valid for {method}")
        try:
            check_hyperparam_values({**load_hyperparams(method, KITCHEN_ENV_ID), **values})
        except HeliosError as exc:
            raise HeliosError(f"{method}: {exc}") from None
    dataset_text = str(Path(dataset).resolve()) if Path(str(dataset)).is_dir() else str(dataset)
    overrides = yaml_safe(dict(pretrain_overrides or {}))
    settings = {
        "dataset": dataset_text, "tasks": train_kwargs["tasks"], "eval_tasks": eval_kwargs["tasks"],
        "env_kwargs": {k: v for k, v in train_kwargs.items() if k != "tasks"}, "eval_freq": int(eval_freq),
        "eval_episodes": int(eval_episodes), "hyperparams": yaml_safe(per_method), "pretrain_epochs": pretrain_epochs,
        "pretrain_overrides": overrides, "priors": given,
        "n_timesteps": n_timesteps, "methods": methods, "seeds": seeds,
    }  # fmt: skip
    needed = sorted({PRIOR_OF[m] for m in methods} - {None}, key=PRIORS.index)  # type: ignore[arg-type]
    if not report_only:
        from sb3_helios.skills.pretrain import load_config

        for name in needed:  # the pretraining settings of each prior to pretrain here: refused now, not in a worker
            if name not in given:
                try:
                    load_config(PRIOR_CONFIGS[name], prior_overrides(overrides, name))
                except HeliosError as exc:
                    raise HeliosError(f"--pretrain-params for the {name} prior: {exc}") from None
    outcomes: list[RunOutcome] = []
    prior_paths: dict[str, str] = {}
    if not report_only:
        out.mkdir(parents=True, exist_ok=True)
        check_settings(out, settings)
        needs_data = any(METHOD_SPECS[m].needs_dataset for m in methods) or any(p not in given for p in needed)
        if needs_data and dataset_text == DEFAULT_DATASET:
            from sb3_helios.data.collect import ensure_default_dataset

            ensure_default_dataset(progress=verbose >= 1)  # collected once if missing (a few minutes)
        outcomes, prior_paths = _schedule(
            out, methods, seeds, n_timesteps, dataset_text, runner, pretrain_epochs, overrides, given, needed,
            per_method, train_kwargs, eval_kwargs, int(eval_freq), int(eval_episodes), int(checkpoint_freq),
            save_replay_buffer, keep_replay_buffers, keep_checkpoints, device, int(num_threads), verbose, refill,
        )  # fmt: skip
    else:
        # The report describes the runs on disk: the folder's recorded settings win over the defaults.
        saved = read_yaml(out / SETTINGS_NAME, "benchmark settings") if (out / SETTINGS_NAME).is_file() else {}
        saved = saved if isinstance(saved, dict) else {}
        n_timesteps = int(saved.get("n_timesteps", n_timesteps))
        eval_kwargs["tasks"] = list(saved.get("eval_tasks") or eval_kwargs["tasks"])
        given = dict(saved.get("priors") or given)
        used = {PRIOR_OF.get(m) for m in saved.get("methods") or methods} - {None}
        needed = [p for p in PRIORS if p in used]
        prior_paths = {name: given.get(name, str(out / "priors" / name / PRIOR_FILES[name])) for name in needed}
    return write_report(out, outcomes, prior_paths, n_timesteps, eval_kwargs["tasks"], set(given))


def check_given_prior(name: str, path: str) -> None:
    """Refuse a ``--prior-<name>`` artifact of the wrong kind (or damaged) up front, with a one-line error.

    helios needs a skill model with its DPM, spirl a skill model (its DPM, if any, is not used),
    flat_prior a flat action prior; each must fit the kitchen (59-D observations, 9-D actions).
    """
    flag = f"--prior-{'flat' if name == 'flat_prior' else name}"
    try:
        if PRIOR_SPECS[name].kind == "flat":
            from sb3_helios.baselines import FlatActionPrior

            artifact = FlatActionPrior.load(path)
        else:
            from sb3_helios.skills.skill_model import SkillModel

            artifact = SkillModel.load(path)
    except HeliosError as exc:
        raise HeliosError(f"{flag}: {exc}") from None
    dims = (int(artifact.obs_dim), int(artifact.action_dim))
    if dims != (59, 9):
        raise HeliosError(f"{flag} {path!r} has obs_dim={dims[0]}, action_dim={dims[1]}; the kitchen needs 59 and 9")
    if name == "helios" and getattr(artifact, "dpm", None) is None:
        raise HeliosError(f"{flag} {path!r} is a skill model without a DPM (a SPIRL prior); pass it as --prior-spirl, "
                          "or a prior pretrained with the kitchen config")  # fmt: skip


def _schedule(out: Path, methods: list[str], seeds: list[int], n_timesteps: int, dataset: str, backend: Any,
              pretrain_epochs: int | None, overrides: dict[str, Any], given: dict[str, str], needed: list[str],
              per_method: dict[str, dict[str, Any]], train_kwargs: dict[str, Any], eval_kwargs: dict[str, Any],
              eval_freq: int, eval_episodes: int, checkpoint_freq: int, save_replay_buffer: bool,
              keep_replay_buffers: bool, keep_checkpoints: bool, device: str, num_threads: int,
              verbose: int, refill: str) -> tuple[list[RunOutcome], dict[str, str]]:  # fmt: skip
    """What to run: the priors to pretrain and every unfinished run, handed to ``backend``, which decides where."""
    out = out.resolve()  # the jobs may run in another working directory, or on another machine
    logs = out / "logs"
    prior_paths = {name: path for name, path in given.items() if name in needed}
    pretrain_jobs = []
    for name in needed:
        if name in prior_paths:
            continue
        pretrain_device = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
        spec = PretrainSpec(name, dataset, str(out / "priors" / name), str(logs / f"pretrain_{name}.log"),
                            pretrain_epochs, prior_overrides(overrides, name), pretrain_device, num_threads)  # fmt: skip
        if spec.artifact.is_file():
            prior_paths[name] = str(spec.artifact)
        else:
            pretrain_jobs.append(spec)
    specs = [
        RunSpec(method, seed, n_timesteps, str(out / "runs" / method / f"seed_{seed}"), str(logs / f"{method}_seed{seed}.log"),
                None, dataset if METHOD_SPECS[method].needs_dataset else None, per_method[method], train_kwargs, eval_kwargs, eval_freq,
                eval_episodes, checkpoint_freq, save_replay_buffer, keep_replay_buffers, keep_checkpoints, device,
                num_threads, 1, refill)  # fmt: skip
        for method in methods for seed in seeds
    ]
    outcomes: dict[tuple[str, int], RunOutcome] = {}
    todo, final_points = [], 0
    for spec in specs:
        state = run_state(spec)
        if state == "done" and not lacks_final_point(spec):
            outcomes[(spec.method, spec.seed)] = RunOutcome(spec.method, spec.seed, "done", spec.log_path)
        else:
            todo.append(spec)
            final_points += state == "done"
    if verbose >= 1:
        finals = f", {final_points} to evaluate at their budget" if final_points else ""
        print(f"bench {out}: {len(specs) - len(todo)} of {len(specs)} runs finished earlier{finals}; "
              f"{len(pretrain_jobs)} prior(s) to pretrain, {len(todo) - final_points} run(s) to train "
              f"on {backend.describe()}")  # fmt: skip
    if todo:
        outcomes.update(backend.run(out, pretrain_jobs, todo, prior_paths, verbose))
    return [outcomes[(s.method, s.seed)] for s in specs], prior_paths


# --------------------------------------------------------------------------- the report
def collect_rows(out: Path) -> list[dict[str, Any]]:
    """Every run's evaluation rows in the bench folder, in method order, then seed, env steps and mode."""
    rows = []
    for path in (out / "runs").glob(f"*/seed_*/{RUN_CSV}"):
        rows.extend(read_rows(path))
    order = {m: i for i, m in enumerate(METHODS)}
    rows.sort(key=lambda r: (order.get(r["method"], len(order)), r["method"], r["seed"], r["env_steps"], MODES.index(r["mode"])))
    return rows


def run_finished(run_dir: Path) -> bool:
    """Whether the run reached the budget it was trained to (its args.yml).

    An interrupted run has only checkpoints, or the zip that Ctrl-C saves short of that budget.
    """
    args_path = run_dir / KITCHEN_ENV_ID / "args.yml"
    if not args_path.is_file():
        return False
    try:
        steps = final_zip_steps(run_dir)
        return steps is not None and steps >= int(read_yaml(args_path, "run arguments")["agent_timesteps"])
    except (HeliosError, KeyError, TypeError, ValueError):
        return False


def published_run_finished(folder: Path, last_step: int) -> bool:
    """Whether a run as ``bench/publish_learning.py`` commits it reached its budget.

    That copy keeps the run's curve and ``config/args.yml`` but not train()'s folder (nor, for most
    seeds, the final zip), so :func:`run_finished` cannot tell: it is finished when its curve reaches
    the env-step budget its args.yml records.
    """
    try:
        return last_step >= int(read_yaml(folder / "config" / "args.yml", "run arguments")["n_timesteps"])
    except (HeliosError, KeyError, TypeError, ValueError):
        return False


def split_finished(out: Path, rows: Sequence[Mapping[str, Any]]) -> tuple[list[Mapping[str, Any]], dict[tuple[str, int], int]]:
    """(rows of finished runs, {(method, seed): last env steps} of the runs still in progress)."""
    finished, in_progress, state = [], {}, {}
    last: dict[tuple[str, int], int] = {}
    for row in rows:
        key = (row["method"], int(row["seed"]))
        last[key] = max(last.get(key, 0), int(row["env_steps"]))
    for row in rows:
        key = (row["method"], int(row["seed"]))
        if key not in state:
            folder = out / "runs" / key[0] / f"seed_{key[1]}"
            run_dir = run_dir_of(folder, key[0])
            published = not run_dir.exists() and (folder / "config" / "args.yml").is_file()
            state[key] = published_run_finished(folder, last[key]) if published else run_finished(run_dir)
        if state[key]:
            finished.append(row)
        else:
            in_progress[key] = max(in_progress.get(key, 0), int(row["env_steps"]))
    return finished, in_progress


def curves(rows: Sequence[Mapping[str, Any]], method: str, mode: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean over seeds, std over seeds) of ``key`` for one method and mode."""
    by_step: dict[int, list[float]] = {}
    for row in rows:
        if row["method"] == method and row["mode"] == mode:
            by_step.setdefault(int(row["env_steps"]), []).append(float(row[key]))
    steps = np.array(sorted(by_step), dtype=np.int64)
    values = [by_step[s] for s in steps]
    return steps, np.array([np.mean(v) for v in values]), np.array([np.std(v) for v in values])


def seed_curves(rows: Sequence[Mapping[str, Any]], method: str, mode: str) -> list[list[Mapping[str, Any]]]:
    """Each seed's evaluation points of ``method`` in ``mode``, in env-step order (seeds in order)."""
    by_seed: dict[int, list[Mapping[str, Any]]] = {}
    for row in rows:
        if row["method"] == method and row["mode"] == mode:
            by_seed.setdefault(int(row["seed"]), []).append(row)
    return [sorted(by_seed[s], key=lambda r: int(r["env_steps"])) for s in sorted(by_seed)]


def final_rows(rows: Sequence[Mapping[str, Any]], method: str, mode: str) -> list[Mapping[str, Any]]:
    """Each seed's last evaluation point of ``method`` in ``mode``."""
    return [curve[-1] for curve in seed_curves(rows, method, mode)]


def late_means(rows: Sequence[Mapping[str, Any]], method: str, mode: str, points: int = LATE_POINTS) -> list[float]:
    """Each seed's mean subtasks over its last ``points`` evaluation points: less noisy than the last point alone."""
    return [float(np.mean([float(r["mean_subtasks"]) for r in curve[-points:]])) for curve in seed_curves(rows, method, mode)]


def _figure(width: float, height: float, ncols: int) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")  # files only; never needs a display
    import matplotlib.pyplot as plt

    return plt.subplots(1, ncols, figsize=(width, height), squeeze=False)


def _save_figure(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            fig.savefig(handle, format="png", dpi=120)
    plt.close(fig)
    return path


def plot_learning_curves(rows: Sequence[Mapping[str, Any]], path: Path, n_tasks: int) -> Path:
    """Mean +- std over seeds against env steps, one colour per method; deterministic solid, stochastic dashed."""
    fig, axes = _figure(11.0, 4.2, 2)
    colours = {m: f"C{i}" for i, m in enumerate(METHODS)}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for ax, key, label, top in ((axes[0, 0], "mean_subtasks", f"subtasks completed (of {n_tasks})", n_tasks),
                                (axes[0, 1], "success_rate", "success rate (all tasks)", 1.0)):  # fmt: skip
        for method in methods:
            for mode, style in zip(MODES, ("-", "--")):
                steps, mean, std = curves(rows, method, mode, key)
                if not len(steps):
                    continue
                colour = colours.get(method, "k")
                ax.plot(steps, mean, style, color=colour, marker="." if len(steps) < 30 else None,
                        label=f"{method} ({mode})")  # fmt: skip
                ax.fill_between(steps, np.clip(mean - std, 0, top), np.clip(mean + std, 0, top), color=colour, alpha=0.12 if mode == MODES[0] else 0.06)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if not rows:
        axes[0, 0].text(0.5, 0.5, "no finished run yet", ha="center", va="center", transform=axes[0, 0].transAxes)
    else:
        axes[0, 1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False, handlelength=3.5)
    fig.suptitle("Learning curves: mean ± std over seeds (solid: deterministic, dashed: stochastic)", fontsize=10)
    return _save_figure(fig, path)


def rliable_section(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], n_tasks: int, path: Path) -> list[str]:
    """The report's rliable section (IQM and stratified-bootstrap CIs of each seed's last point) and its
    performance-profile figure at ``path``; a note instead where rliable cannot be imported."""
    lines = ["## IQM and 95 % stratified-bootstrap CIs (rliable)", ""]
    missing = bench_stats.rliable_unavailable()
    if missing is not None:
        return lines + [f"Not computed: rliable does not import here ({missing}). "
                        "`pip install -e \".[report]\"`, then `helios-sb3 bench --report-only --out <folder>`.", ""]  # fmt: skip
    scores = {mode: {m: [float(r["mean_subtasks"]) for r in final_rows(rows, m, mode)] for m in methods} for mode in MODES}
    estimates = {mode: bench_stats.iqm_intervals(scores[mode]) for mode in MODES}
    taus = bench_stats.profile_thresholds(n_tasks)
    fig, axes = _figure(11.0, 4.0, len(MODES))
    colours = {m: f"C{i}" for i, m in enumerate(METHODS)}
    for ax, mode in zip(axes[0], MODES):
        profiles, cis = bench_stats.performance_profiles(scores[mode], taus)
        bench_stats.plot_performance_profiles(ax, profiles, cis, taus, n_tasks, colours, f"{mode} policy")
    fig.suptitle("Performance profiles: each seed's last point, 95 % stratified-bootstrap bands (rliable)", fontsize=10)
    _save_figure(fig, path)
    lines += [f"Each seed's run scored by its last point (the table above), in subtasks completed of {n_tasks} "
              f"(rliable's normalised score is this divided by {n_tasks}): interquartile mean over seeds, with the 95 % "
              f"percentile interval of rliable's stratified bootstrap over seeds ({bench_stats.BOOTSTRAP_REPS:,} resamples, "
              f"seed {bench_stats.BOOTSTRAP_SEED}, so the same CSVs give the same numbers). At these seed counts: with fewer "
              "than 4 seeds the IQM is the mean, and with 2 or 3 seeds the interval is [lowest seed, highest seed], a "
              "description of these seeds, not a population interval (for helios against spirl, the Welch interval "
              "below is the test); one seed has no interval.", "",
              "| method | seeds | IQM det. [95 % CI] | IQM stoch. [95 % CI] |", "|---|---:|---:|---:|"]  # fmt: skip
    for method in methods:
        shown = [estimates[mode].get(method) for mode in MODES]
        runs = [e.n_runs for e in shown if e is not None]
        if runs:
            lines.append(_table_row([method, str(max(runs)), *("–" if e is None else e.text() for e in shown)]))
    lines += ["", f"Performance profiles (`{path.name}`): the fraction of runs whose last point exceeds tau subtasks "
              "(rliable's score distribution; at tau = 0, the runs that completed anything), with 95 % bootstrap bands.",
              "", f"![performance profiles]({path.name})", ""]  # fmt: skip
    return lines


@dataclass
class PriorFacts:
    """Phase I facts of one prior, for the report."""

    name: str
    path: str
    source: str  # "pretrained here" or "given"
    methods: list[str]
    epochs: int | None = None
    final_loss: float | None = None
    num_clusters: int | None = None
    max_clusters: int | None = None  # the DPM's truncation cap (max_components)
    metrics: list[dict[str, Any]] = field(default_factory=list)


def prior_facts(name: str, path: str, given: bool, methods: Sequence[str]) -> PriorFacts:
    """Epochs, final loss and DPM clusters of a prior, from its run's metrics.csv (or the artifact's metadata)."""
    facts = PriorFacts(name, path, "given" if given else "pretrained here", [m for m in methods if PRIOR_OF.get(m) == name])
    metrics_csv = Path(path).parent / "metrics.csv"
    if metrics_csv.is_file():
        with open(metrics_csv, newline="") as handle:
            facts.metrics = [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    elif name == "flat_prior" and Path(path).is_file():
        from sb3_helios.baselines import FlatActionPrior

        facts.metrics = list(FlatActionPrior.load(path).metadata.get("metrics") or [])
    if facts.metrics:
        last = facts.metrics[-1]
        facts.epochs = len(facts.metrics)
        loss = last.get("loss", last.get("nll"))
        facts.final_loss = None if loss is None or loss == "" else float(loss)
        if name != "flat_prior" and last.get("num_clusters") not in (None, ""):
            facts.num_clusters = int(last["num_clusters"])
    if name != "flat_prior" and (facts.num_clusters is None or name == "helios") and Path(path).is_file():
        from sb3_helios.skills.skill_model import SkillModel

        model = SkillModel.load(path)
        if facts.num_clusters is None:
            facts.num_clusters = int(model.n_components)
        if name == "helios" and model.dpm is not None:
            facts.max_clusters = int(model.dpm.max_components)  # the truncation cap pretraining used
    return facts


def _number(text: str) -> Any:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return text
    return int(value) if value.is_integer() and "." not in text and "e" not in text.lower() else value


def plot_phase1(facts: Sequence[PriorFacts], path: Path) -> Path:
    """The paper's Fig. 3 for each prior: skill-model loss, flat-prior NLL and DPM clusters per epoch."""
    fig, axes = _figure(13.0, 3.8, 3)
    ax_loss, ax_nll, ax_k = axes[0]
    for f in facts:
        if not f.metrics:
            continue
        epochs = [r.get("epoch", i) for i, r in enumerate(f.metrics)]
        if f.name == "flat_prior":
            ax_nll.plot(epochs, [float(r["nll"]) for r in f.metrics], marker=".", label="train")
            val = [float(r.get("val_nll", math.nan)) for r in f.metrics]
            if np.isfinite(val).any():
                ax_nll.plot(epochs, val, marker=".", label="validation")
            continue
        ax_loss.plot(epochs, [float(r["loss"]) for r in f.metrics], marker=".", label=f.name)
        if f.name != "spirl" and "num_clusters" in f.metrics[0]:  # SPIRL's prior is one Gaussian
            ax_k.plot(epochs, [int(r["num_clusters"]) for r in f.metrics], marker=".", drawstyle="steps-post", label=f.name)
    ax_loss.set_title("skill models: Phase I loss")
    ax_nll.set_title("flat action prior: NLL per step")
    ax_k.set_title("DPM clusters")
    for ax in (ax_loss, ax_nll, ax_k):
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not in this benchmark", ha="center", va="center", transform=ax.transAxes)
    return _save_figure(fig, path)


def _fmt(values: Sequence[float], digits: int = 2, scale: float = 1.0) -> str:
    if not values:
        return "–"
    arr = scale * np.asarray(values, dtype=np.float64)
    return f"{arr.mean():.{digits}f} ± {arr.std():.{digits}f}" if len(arr) > 1 else f"{arr[0]:.{digits}f}"


def _shown_path(path: str | Path, base: Path | None = None) -> str:
    """``path`` relative to ``base`` (default: the working directory) when it lies under it, else as given.

    A report names files beside it, not this machine's folders.
    """
    resolved, root = Path(path).resolve(), (Path.cwd() if base is None else Path(base)).resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def _table_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def write_report(out: Path, outcomes: Sequence[RunOutcome], prior_paths: Mapping[str, str], n_timesteps: int,
                 eval_tasks: Sequence[str], given: set[str] | frozenset[str] = frozenset()) -> BenchResult:  # fmt: skip
    """``evaluations.csv``, ``learning_curves.png``, ``performance_profile.png``, ``phase1/`` and ``results.md`` from the runs on disk."""
    out.mkdir(parents=True, exist_ok=True)
    all_rows = collect_rows(out)
    csv_path = out / "evaluations.csv"
    write_rows(all_rows, csv_path)  # every point, finished runs or not
    rows, in_progress = split_finished(out, all_rows)  # the table and figure: finished runs only
    curves_path = plot_learning_curves(rows, out / "learning_curves.png", len(eval_tasks))
    methods = list(dict.fromkeys([*(r["method"] for r in all_rows), *(o.method for o in outcomes)]))
    facts = []
    for name, path in sorted(prior_paths.items(), key=lambda item: PRIORS.index(item[0])):
        if Path(path).is_file():
            f = prior_facts(name, path, name in given, methods or METHODS)
            facts.append(f)
            if f.metrics:
                _write_csv(f.metrics, out / "phase1" / f"{name}_metrics.csv")
    phase1 = plot_phase1(facts, out / "phase1" / "phase1.png") if facts else None
    settings = read_yaml(out / SETTINGS_NAME, "benchmark settings") if (out / SETTINGS_NAME).is_file() else {}

    lines = ["# Learning benchmark: FrankaKitchen-v1", ""]
    lines.append(f"Tasks evaluated: {', '.join(eval_tasks)} ({len(eval_tasks)} subtasks); trained on: "
                 f"{', '.join(settings.get('tasks') or eval_tasks)}. Dataset: `{settings.get('dataset', '?')}`.")  # fmt: skip
    env_kwargs = settings.get("env_kwargs") or {}
    if env_kwargs:
        paper_episode = env_kwargs.get("max_episode_steps", PAPER_EPISODE_STEPS) == PAPER_EPISODE_STEPS
        lines.append("Kitchen settings: " + ", ".join(f"`{k}: {v}`" for k, v in sorted(env_kwargs.items()))
                     + (" (the paper's and the env's own episode length)." if paper_episode else
                        f" (not the paper's: its episodes, like the env's own, are {PAPER_EPISODE_STEPS} steps)."))  # fmt: skip
    lines.append(f"Budget {n_timesteps:,} env steps per run; evaluation every {settings.get('eval_freq', '?')} env steps, "
                 f"{settings.get('eval_episodes', '?')} episodes per mode (episode i seeded {EVAL_SEED} + i for all runs).")  # fmt: skip
    overrides = {m: hp for m, hp in (settings.get("hyperparams") or {}).items() if hp and m in methods}
    if overrides:
        lines.append("Hyperparameters changed from the zoo configs (`-params`): " + "; ".join(
            f"{m}: " + ", ".join(f"`{k}: {v}`" for k, v in sorted(hp.items())) for m, hp in overrides.items()) + ".")  # fmt: skip
    # The paper's figures are for its 4-task list; against another list they would mislead.
    paper_tasks = list(eval_tasks) == list(DEFAULT_TASKS)
    if not paper_tasks:
        lines.append(f"**The paper's figures are for its {len(DEFAULT_TASKS)} tasks ({', '.join(DEFAULT_TASKS)}); "
                     "these tasks differ, so the table has no paper column.**")  # fmt: skip
    elif n_timesteps < PAPER_BUDGET:
        lines.append(f"**The paper's figures are at {PAPER_BUDGET:,} env steps; this benchmark's budget is "
                     f"{n_timesteps:,}, so its numbers are not comparable to them.**")  # fmt: skip
    columns = ["method", "seeds", "env steps", "subtasks (deterministic)", "subtasks (stochastic)", "success det. (%)",
               "success stoch. (%)", f"last {LATE_POINTS} points, det.", "train wall time (s)"]  # fmt: skip
    if paper_tasks:
        columns.append("paper (1.5M env steps)")
    lines += ["", "## Final evaluation (each seed's last point; mean ± std over seeds)", "",
              _table_row(columns), "|" + "---|" * len(columns)]  # fmt: skip
    for method in methods:
        det, sto = final_rows(rows, method, MODES[0]), final_rows(rows, method, MODES[1])
        steps = sorted({int(r["env_steps"]) for r in det})
        steps_text = "–" if not steps else (f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}–{steps[-1]:,}")
        cells = [method, str(len(det)), steps_text, _fmt([r["mean_subtasks"] for r in det]),
                 _fmt([r["mean_subtasks"] for r in sto]), _fmt([r["success_rate"] for r in det], 1, 100),
                 _fmt([r["success_rate"] for r in sto], 1, 100), _fmt(late_means(rows, method, MODES[0])),
                 _fmt([r["wall_time_s"] for r in det], 0)]  # fmt: skip
        lines.append(_table_row(cells + [PAPER_RESULTS.get(method, "–")] if paper_tasks else cells))
    if in_progress:
        lines += ["", "Not in the table or the figure, because they have not reached their budget yet "
                  "(their points are in `evaluations.csv`; the same command resumes them): "
                  + ", ".join(f"{m} seed {k} (last point {step:,} env steps)" for (m, k), step in in_progress.items()) + "."]  # fmt: skip
    paper_text = ("Paper (HELIOS, Franka Kitchen microwave-kettle-bottom burner-light, 5 seeds): HELIOS > 3.7 of 4 "
                  "subtasks, SPIRL below it, SAC, BC and SSP < 0.5. ") if paper_tasks else ""
    lines += ["", paper_text + "Wall time: training only (evaluations excluded), "
              f"summed over resumed invocations. \"Last {LATE_POINTS} points\": each seed's mean over its last "
              f"{LATE_POINTS} evaluations (deterministic), then mean ± std over seeds; one point of 10 episodes "
              "can be a lucky one.", "", "![learning curves](learning_curves.png)", ""]  # fmt: skip
    lines += rliable_section(rows, methods, len(eval_tasks), out / "performance_profile.png")
    if {"helios", "spirl"} <= set(methods) and paper_tasks:
        gaps = [g for mode in reversed(MODES) for g in method_gaps(rows, "helios", "spirl", mode)]
        gap_lines = gap_table(gaps, "helios", "spirl")
        if gap_lines:
            lines += ["## helios against spirl, budget by budget (the paper's claim: helios above)", "",
                      "Mean subtasks over seeds at each budget (stochastic first: the reference evaluates by sampling), "
                      "the difference with its 95 % Welch confidence interval over seeds, and the published closed-loop "
                      "SPIRL curve (clvrai/spirl, kitchen-mixed, 280-step episodes) where it has points.", "",
                      *gap_lines, ""]  # fmt: skip
    lines += ["## Phase I: the priors", "",
              "| prior | used by | source | epochs | final loss | DPM clusters |", "|---|---|---|---|---|---|"]  # fmt: skip
    for f in facts:
        clusters = "– (action prior)" if f.name == "flat_prior" else ("1 (single Gaussian, no DPM)" if f.name == "spirl"
                                                                     else str(f.num_clusters))  # fmt: skip
        if f.max_clusters is not None and f.num_clusters is not None:
            clusters += f" (cap {f.max_clusters})"
        loss = "–" if f.final_loss is None else f"{f.final_loss:.4g}"
        lines.append(f"| {f.name} | {', '.join(f.methods) or '–'} | {f.source} (`{_shown_path(f.path)}`) | {f.epochs or '–'} | {loss} | {clusters} |")
    if phase1 is not None:
        lines += ["", "Loss and DPM clusters per epoch (the paper's Fig. 3; the paper reports up to ~12 clusters early, "
                  "settling at 6-8):", "", "![phase 1](phase1/phase1.png)"]  # fmt: skip
    if outcomes:
        lines += ["", "## This invocation", "", "| method | seed | status | log |", "|---|---|---|---|"]
        for o in outcomes:
            status = o.status + (f": {o.error}" if o.error else "")
            lines.append(f"| {o.method} | {o.seed} | {status} | `{_shown_path(o.log_path, out)}` |")
    md_path = out / "results.md"
    atomic_write_text("\n".join(lines) + "\n", md_path)
    return BenchResult(out, csv_path, curves_path, md_path, phase1, list(outcomes), dict(prior_paths))
