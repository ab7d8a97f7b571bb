"""The benchmark's jobs: one training run (:func:`execute_run`) or one pretraining (:func:`execute_pretrain`), each resumable.

A job is plain data (:class:`RunSpec`, :class:`PretrainSpec`) so a backend
(:mod:`sb3_helios.backends`) can send it to a worker process, a Ray task or a Slurm job. Killed at
any moment, a job continues from its folder when submitted again: a run whose final zip holds its
budget is not redone, any other run with a snapshot resumes through ``train(resume=True)``, a run
without one starts over; an interrupted skill-model pretraining resumes from its checkpoint.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import shutil
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from sb3_helios.benchmark.evaluations import LearningCurveCallback, read_rows
from sb3_helios.benchmark.settings import RUN_CSV, default_env_id, prior_artifact
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_write_csv, exit_if_orphaned
from sb3_helios.methods import METHODS as METHOD_SPECS
from sb3_helios.methods import PRIORS as PRIOR_SPECS
from sb3_helios.methods import get_method
from sb3_helios.train import CHECKPOINT_PREFIX, latest_snapshot, read_yaml, zip_data, zip_problem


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
    overlap: bool = False  # the env in a worker process while the update runs (train()'s ``overlap``)
    env_id: str = field(default_factory=default_env_id)  # the env trained and evaluated on (its domain's)

    @property
    def run_dir(self) -> Path:
        """train()'s run folder of this run."""
        return run_dir_of(self.folder, self.method, self.env_id)

    @property
    def csv_path(self) -> Path:
        """The run's learning curve (``evaluations.csv``)."""
        return Path(self.folder) / RUN_CSV

    # The backends' job protocol (sb3_helios.backends.base.RunJob).
    @property
    def name(self) -> str:
        """For logs and scheduler job names: ``sac_seed0``."""
        return f"{self.method}_seed{self.seed}"

    @property
    def title(self) -> str:
        """For the bench's progress lines: ``sac seed 0``."""
        return f"{self.method} seed {self.seed}"

    @property
    def key(self) -> tuple[str, int]:
        """Its key in the backend's outcomes: ``(method, seed)``."""
        return (self.method, self.seed)

    @property
    def provides(self) -> None:
        """A run makes no prior."""
        return None

    @property
    def requires(self) -> str | None:
        """The prior its method trains with (the registry's), None for none."""
        return get_method(self.method).prior

    def with_prior(self, artifact: str) -> RunSpec:
        """This run with the artifact of the prior it requires."""
        return replace(self, prior=artifact)

    def execute(self) -> RunOutcome:
        """:func:`execute_run`."""
        return execute_run(self)

    def failed(self, error: str) -> RunOutcome:
        """Its outcome when it raised, or its worker died."""
        return RunOutcome(self.method, self.seed, "failed", self.log_path, error)

    def skipped(self, reason: str) -> RunOutcome:
        """Its outcome when its prior's pretraining failed."""
        return RunOutcome(self.method, self.seed, "skipped", self.log_path, reason)

    def summary(self, outcome: RunOutcome) -> str:
        """``trained in 12 s``, or ``failed (error; see log)``."""
        return outcome.status + (
            f" ({outcome.error}; see {outcome.log_path})" if outcome.error else f" in {outcome.elapsed_s:.0f} s"
        )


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


def run_dir_of(folder: str | os.PathLike, method: str, env_id: str | None = None) -> Path:
    """train()'s run folder inside a benchmark run's log folder ``runs/<method>/seed_<k>`` (``env_id``: the default domain's)."""
    return Path(folder) / method / f"{default_env_id() if env_id is None else env_id}_1"


def env_id_of(run_dir: Path) -> str:
    """The env id of train()'s run folder ``<env id>_<N>``."""
    return Path(run_dir).name.rsplit("_", 1)[0]


def final_zip_steps(run_dir: Path, env_id: str | None = None) -> int | None:
    """Agent steps held by the run's final zip (``None`` without an intact one: missing, truncated or overwritten).

    ``env_id``: the run's env (None: the one the folder's name says).
    """
    final = run_dir / f"{env_id_of(run_dir) if env_id is None else env_id}.zip"
    if not final.is_file() or zip_problem(final) is not None:
        return None
    return int(zip_data(final).get("num_timesteps", 0))


def run_state(spec: RunSpec) -> str:
    """``'done'`` (an intact final zip holds the budget), ``'resume'`` (a snapshot to continue) or ``'new'``.

    A run without its final save (killed after its last checkpoint, or its final zip damaged)
    resumes: ``train(resume=True)`` makes its end from the newest intact snapshot, at the budget
    without training more.
    """
    return run_folder_state(spec.run_dir, spec.env_id, spec.n_timesteps)


def run_folder_state(run_dir: Path, env_id: str, n_timesteps: int) -> str:
    """:func:`run_state` of train()'s run folder ``run_dir`` on ``env_id`` with a budget of ``n_timesteps`` env steps."""
    args_path = run_dir / env_id / "args.yml"
    if not args_path.is_file():
        return "new"
    try:
        args = read_yaml(args_path, "run arguments")
        horizon = int(args.get("skill_horizon", 1))
        steps = final_zip_steps(run_dir, env_id)
        if steps is not None and steps >= n_timesteps // horizon:
            return "done"
        return "resume" if latest_snapshot(run_dir, env_id) is not None else "new"
    except (HeliosError, AttributeError, TypeError, ValueError):
        return "new"  # a damaged run folder: start it over


def curve_callback(spec: RunSpec) -> LearningCurveCallback:
    """The run's evaluation callback (its curve goes to ``spec.csv_path``, its episodes to the run folder's ``evaluations.npz``)."""
    return LearningCurveCallback(spec.method, spec.seed, spec.csv_path, METHOD_SPECS[spec.method].load_family, spec.eval_env_kwargs,
                                 spec.eval_freq, spec.eval_episodes, budget=spec.n_timesteps, verbose=1,
                                 npz_path=spec.run_dir / "evaluations.npz", env_id=spec.env_id)  # fmt: skip


def lacks_final_point(spec: RunSpec) -> bool:
    """A finished run whose curve stops short of its budget (trained before the end of training was evaluated)."""
    rows = read_rows(spec.csv_path)
    return bool(rows) and max(r["env_steps"] for r in rows) < spec.n_timesteps


def evaluate_final_point(spec: RunSpec) -> None:
    """Evaluate a finished run's final zip at its budget, as :class:`LearningCurveCallback` does at the end of training.

    The point gets the wall time the zip saved (:data:`~sb3_helios.benchmark.evaluations.WALL_TIME_ATTR`);
    a zip from before it was saved keeps the run's last recorded wall time (the training time after it was not measured).
    """
    from stable_baselines3.common.logger import configure

    from sb3_helios.evaluate import load_for_evaluation

    model, _ = load_for_evaluation(spec.run_dir / f"{spec.env_id}.zip", algo=spec.method, device=spec.device)
    model.set_logger(configure(None, []))
    callback = curve_callback(spec)
    callback.init_callback(model)
    try:
        callback.evaluate_final_point()
    finally:
        callback.close()


# --------------------------------------------------------------------------- running a job in a worker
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
    start = time.perf_counter()
    state = run_state(spec)
    if state == "done" and not lacks_final_point(spec):
        return RunOutcome(spec.method, spec.seed, "done", spec.log_path)
    if spec.num_threads > 0:
        torch.set_num_threads(spec.num_threads)
    with _logging_to(spec.log_path):
        try:
            if state == "done":
                print(f"=== {_stamp()} {spec.method} seed {spec.seed}: finished earlier; evaluating its final zip "
                      f"at the budget, {spec.n_timesteps} env steps", flush=True)  # fmt: skip
                evaluate_final_point(spec)
                status = "final point evaluated"
            else:
                _train_run(spec, state)
                status = "resumed" if state == "resume" else "trained"
        except KeyboardInterrupt:  # train() saved the run (Ctrl-C, or SIGTERM from the parent or its death)
            exit_if_orphaned()
            raise
        except Exception as exc:  # recorded: one failed run must not stop the others
            traceback.print_exc()
            return RunOutcome(spec.method, spec.seed, "failed", spec.log_path, f"{type(exc).__name__}: {exc}",
                              time.perf_counter() - start)  # fmt: skip
    return RunOutcome(spec.method, spec.seed, status, spec.log_path, elapsed_s=time.perf_counter() - start)


def _train_run(spec: RunSpec, state: str) -> None:
    """``train()`` the run from scratch (``'new'``) or from its newest snapshot (``'resume'``), then tidy its folder."""
    from sb3_helios.train import train

    print(f"=== {_stamp()} {spec.method} seed {spec.seed}: {'resuming' if state == 'resume' else 'new run'} "
          f"to {spec.n_timesteps} env steps", flush=True)  # fmt: skip
    if state == "new":
        shutil.rmtree(Path(spec.folder) / spec.method, ignore_errors=True)
        spec.csv_path.unlink(missing_ok=True)
    train(
        algo=spec.method, env_id=spec.env_id, prior=spec.prior, n_timesteps=spec.n_timesteps, seed=spec.seed,
        hyperparams=spec.hyperparams, eval_freq=-1, eval_episodes=spec.eval_episodes,
        save_freq=spec.checkpoint_freq, log_folder=spec.folder, device=spec.device,
        env_kwargs=spec.env_kwargs, save_replay_buffer=spec.save_replay_buffer, resume=state == "resume",
        verbose=spec.verbose, callback=curve_callback(spec), dataset=spec.dataset, refill=spec.refill,
        overlap=spec.overlap,
    )  # fmt: skip
    _tidy_finished(spec)
    print(f"=== {_stamp()} finished", flush=True)


def _tidy_finished(spec: RunSpec) -> None:
    """Drop a finished run's intermediate checkpoints and replay buffers (each can be GBs) unless asked to keep them.

    A checkpoint's buffer goes with its checkpoint; ``--keep-replay-buffers`` keeps the final zip's own
    ``replay_buffer.pkl`` (what an extension resumes from), not a second copy from the last checkpoint.
    """
    run_dir = spec.run_dir
    checkpoint_buffers = list(run_dir.glob(f"{CHECKPOINT_PREFIX}_replay_buffer_*_steps.pkl"))
    if not spec.keep_checkpoints:
        for path in [*run_dir.glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"), *checkpoint_buffers]:
            path.unlink(missing_ok=True)
    if not spec.keep_replay_buffers:
        for path in [*checkpoint_buffers, run_dir / "replay_buffer.pkl"]:
            path.unlink(missing_ok=True)


# --------------------------------------------------------------------------- pretraining a prior
@dataclass
class PretrainSpec:
    """One prior to pretrain (seed 0) with its domain's pretraining ``config``, cached in ``folder``."""

    prior: str
    config: str  # the packaged pretraining config (the domain's for this prior: DomainSpec.prior_config)
    dataset: str
    folder: str
    log_path: str
    epochs: int | None
    overrides: dict[str, Any]
    device: str
    num_threads: int

    @property
    def artifact(self) -> Path:
        """The artifact pretraining writes (``skill_model.pt`` or ``flat_prior.pt``)."""
        return Path(self.folder) / prior_artifact(self.prior)

    # The backends' job protocol (sb3_helios.backends.base.Job).
    @property
    def name(self) -> str:
        """For logs and scheduler job names: ``pretrain_helios``."""
        return f"pretrain_{self.prior}"

    @property
    def title(self) -> str:
        """For the bench's progress lines: ``prior helios``."""
        return f"prior {self.prior}"

    @property
    def provides(self) -> str:
        """The prior it pretrains."""
        return self.prior

    @property
    def requires(self) -> None:
        """A pretraining needs no prior."""
        return None

    def execute(self) -> str:
        """:func:`execute_pretrain` (returns the artifact)."""
        return execute_pretrain(self)

    def summary(self, artifact: str) -> str:
        """The artifact."""
        return str(artifact)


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
        print(f"=== {_stamp()} pretraining the {spec.prior} prior (config {spec.config})", flush=True)
        if PRIOR_SPECS[spec.prior].kind == "flat":
            from sb3_helios.baselines import pretrain_flat_prior

            folder.mkdir(parents=True, exist_ok=True)
            prior = pretrain_flat_prior(spec.dataset, spec.artifact, config=spec.config, epochs=spec.epochs,
                                        seed=0, device=spec.device, overrides=spec.overrides)  # fmt: skip
            atomic_write_csv(prior.metadata["metrics"], folder / "metrics.csv")
        else:
            from sb3_helios.skills.pretrain import CHECKPOINT_NAME, load_config, pretrain

            config = load_config(spec.config, spec.overrides)
            resume = (folder / CHECKPOINT_NAME).is_file()
            pretrain(spec.dataset, folder, config=config, epochs=spec.epochs, seed=None if resume else 0,
                     device=spec.device, resume=resume, force=not resume, progress=False)  # fmt: skip
        print(f"=== {_stamp()} wrote {spec.artifact}", flush=True)
    return str(spec.artifact)
