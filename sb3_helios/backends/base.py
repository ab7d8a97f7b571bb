"""What every backend shares: the :class:`Backend` interface and the one scheduler that drives it.

The scheduler decides *what* may run: each prior is pretrained once, and a run that needs a
prior is submitted when its pretraining has finished (runs that need none start at once). A
backend decides *where*: :meth:`Backend.submit` hands one job (a :class:`~sb3_helios.benchmark.jobs.PretrainSpec`
or a :class:`~sb3_helios.benchmark.jobs.RunSpec`) to worker processes, Ray or Slurm. Every job is
resumable on its own (:func:`~sb3_helios.benchmark.jobs.execute_run`): killed at any moment, it
continues from its run folder's last snapshot when submitted again, so a backend may retry or
requeue it freely.
"""

from __future__ import annotations

import abc
import contextlib
import datetime
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

from sb3_helios.benchmark.jobs import PretrainSpec, RunOutcome, RunSpec, execute_pretrain, execute_run
from sb3_helios.benchmark.settings import PRIOR_OF
from sb3_helios.common.io import ignore_repeated_signals

Job = PretrainSpec | RunSpec


def job_function(job: Job) -> Callable[[Any], Any]:
    """The library call that executes ``job``: :func:`execute_pretrain` (returns the artifact) or :func:`execute_run`."""
    return execute_pretrain if isinstance(job, PretrainSpec) else execute_run


def job_name(job: Job) -> str:
    """A short name for logs and scheduler job names: ``pretrain_helios`` or ``sac_seed0``."""
    return f"pretrain_{job.prior}" if isinstance(job, PretrainSpec) else f"{job.method}_seed{job.seed}"


def _stamp() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


@contextlib.contextmanager
def stop_is_not_cut_short() -> Iterator[None]:
    """While a backend waits for its jobs to save, further Ctrl-C / SIGTERM are ignored (a late Ctrl-C still stops).

    ``timeout -s INT`` and a terminal's Ctrl-C signal the bench twice; a second interrupt would cut
    the wait short and lose the runs being saved. Only the main thread can set handlers.
    """
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        repeated = ignore_repeated_signals()
        old = {sig: signal.signal(sig, repeated) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


class Backend(abc.ABC):
    """Where the benchmark's jobs execute: open, submit jobs, wait for the first to finish, stop, close.

    Subclasses implement the five primitives with their scheduler's own facilities; :meth:`run`
    (the dependency order, outcomes and messages) is the same for all.
    """

    #: The ``--backend`` name.
    name: ClassVar[str]

    @abc.abstractmethod
    def open(self, out: Path, n_jobs: int) -> None:
        """Start (connect to the cluster, make the pool) for at most ``n_jobs`` jobs of the bench folder ``out``."""

    @abc.abstractmethod
    def submit(self, job: Job) -> Any:
        """Start ``job`` (or queue it) and return a handle for :meth:`wait` and :meth:`result`."""

    @abc.abstractmethod
    def wait(self, handles: Sequence[Any]) -> list[Any]:
        """Block until at least one of ``handles`` has finished; return the finished ones."""

    @abc.abstractmethod
    def result(self, handle: Any) -> Any:
        """The finished job's return value (raises what the job raised, or why it died)."""

    @abc.abstractmethod
    def stop(self, handles: Sequence[Any]) -> None:
        """On Ctrl-C or ``kill``: drop the jobs not started, have each running one save its run, and wait for them."""

    def close(self) -> None:  # noqa: B027 (optional hook: most backends hold nothing to release)
        """Release what :meth:`open` took (also after :meth:`stop`)."""

    def describe(self) -> str:
        """Where the jobs run, for the bench's progress line."""
        return self.name

    def run(self, out: Path, pretrain_jobs: Sequence[PretrainSpec], runs: Sequence[RunSpec], prior_paths: dict[str, str],
            verbose: int = 1) -> dict[tuple[str, int], RunOutcome]:  # fmt: skip
        """Pretrain ``pretrain_jobs``, then each run once its prior is in ``prior_paths`` (updated); the runs' outcomes.

        :param out: the bench folder (a backend may keep its own files there, e.g. Slurm's job logs).

        A failed pretraining skips the runs that need it; a failed run does not stop the others.
        """
        outcomes: dict[tuple[str, int], RunOutcome] = {}
        waiting = list(runs)
        jobs: dict[Any, Job] = {}

        def submit(job: Job) -> None:
            jobs[self.submit(job)] = job
            if verbose >= 1:  # a scheduler may queue it: "submitted", not "started"
                is_prior = isinstance(job, PretrainSpec)
                what = f"prior {job.prior}: pretraining" if is_prior else f"{job.method} seed {job.seed}: submitted"
                print(f"  {what} ({_stamp()}; follow it in {job.log_path})", flush=True)

        def submit_ready() -> None:
            for spec in list(waiting):
                prior = PRIOR_OF[spec.method]
                if prior is None or prior in prior_paths:
                    spec.prior = prior_paths.get(prior) if prior else None
                    waiting.remove(spec)
                    submit(spec)

        self.open(Path(out), len(runs) + len(pretrain_jobs))
        try:
            for job in pretrain_jobs:
                submit(job)
            submit_ready()
            while jobs:
                for handle in self.wait(list(jobs)):
                    self._finished(jobs.pop(handle), handle, prior_paths, waiting, outcomes, verbose)
                submit_ready()
        except KeyboardInterrupt:
            self.stop(list(jobs))
            raise
        finally:
            self.close()
        return outcomes

    def _finished(self, job: Job, handle: Any, prior_paths: dict[str, str], waiting: list[RunSpec],
                  outcomes: dict[tuple[str, int], RunOutcome], verbose: int) -> None:  # fmt: skip
        """Record a finished job: a prior's artifact (or the runs it skips), or a run's outcome."""
        try:
            value, error = self.result(handle), None
        except Exception as exc:  # a dead worker, a lost node, or the job's own error
            value, error = None, f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
        if isinstance(job, PretrainSpec):
            if error is None:
                prior_paths[job.prior] = str(value)
                if verbose >= 1:
                    print(f"  prior {job.prior}: {value}")
                return
            reason = f"pretraining the {job.prior} prior failed ({error}); see {job.log_path}"
            if verbose >= 1:
                print(f"  {reason}")
            for spec in [s for s in waiting if PRIOR_OF[s.method] == job.prior]:
                outcomes[(spec.method, spec.seed)] = RunOutcome(spec.method, spec.seed, "skipped", spec.log_path, reason)
                waiting.remove(spec)
            return
        outcome = value if error is None else RunOutcome(job.method, job.seed, "failed", job.log_path, error)
        outcomes[(job.method, job.seed)] = outcome
        if verbose >= 1:
            extra = f" ({outcome.error}; see {outcome.log_path})" if outcome.error else f" in {outcome.elapsed_s:.0f} s"
            print(f"  {outcome.method} seed {outcome.seed}: {outcome.status}{extra}")
