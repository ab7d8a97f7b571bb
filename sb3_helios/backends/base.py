"""What every backend shares: the :class:`Job` protocol, the :class:`Backend` interface and the one scheduler that drives it.

The scheduler decides *what* may run: each prior is pretrained once, and a run that needs a
prior is submitted when its pretraining has finished (runs that need none start at once). A
backend decides *where*: :meth:`Backend.submit` hands one :class:`Job` to worker processes, Ray
or Slurm. The backends know jobs through the protocol only (the benchmark's pretrainings and runs
implement it, :mod:`sb3_helios.benchmark.jobs`): this package imports nothing of the benchmark.
Every job is resumable on its own (:meth:`Job.execute`): killed at any moment, it continues from
its run folder's last snapshot when submitted again, so a backend may retry or requeue it freely.
"""

from __future__ import annotations

import abc
import contextlib
import datetime
import signal
import threading
from collections.abc import Hashable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar, Protocol, cast

from sb3_helios.common.io import ignore_repeated_signals


class Job(Protocol):
    """One unit of work a backend executes: a pretraining (it ``provides`` a prior) or a run (it may ``require`` one).

    Plain, picklable data with methods (Ray and submitit send it to other processes).
    """

    @property
    def name(self) -> str:
        """A short name for logs and scheduler job names: ``pretrain_helios`` or ``sac_seed0``."""

    @property
    def title(self) -> str:
        """What the bench's progress lines call it: ``prior helios`` or ``sac seed 0``."""

    @property
    def log_path(self) -> str:
        """The file its output goes to."""

    @property
    def provides(self) -> str | None:
        """The prior this job makes (a pretraining; its :meth:`execute` returns the artifact), else None."""

    @property
    def requires(self) -> str | None:
        """The prior this job needs before it may start (None: it starts at once)."""

    def execute(self) -> Any:
        """Do the work, in the process it was sent to (resumable: killed, it continues when executed again)."""

    def summary(self, value: Any) -> str:
        """The progress line's text for what :meth:`execute` returned (or a run's :meth:`RunJob.failed` outcome)."""


class RunJob(Job, Protocol):
    """A job whose result is an outcome :meth:`Backend.run` reports (a training run), under :attr:`key`."""

    @property
    def key(self) -> Hashable:
        """Its key in the outcomes :meth:`Backend.run` returns (a run's ``(method, seed)``)."""

    def with_prior(self, artifact: str) -> RunJob:
        """This job with the artifact of the prior it :attr:`requires` (once pretrained, or given)."""

    def failed(self, error: str) -> Any:
        """Its outcome when it raised, or its worker died: ``error`` is the one-line reason."""

    def skipped(self, reason: str) -> Any:
        """Its outcome when it never ran (the pretraining of its prior failed): ``reason`` says so."""


def execute(job: Job) -> Any:
    """What a worker process, Ray task or Slurm job calls: :meth:`Job.execute` (a module function: it pickles by name)."""
    return job.execute()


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

    def preflight(self) -> None:  # noqa: B027 (optional hook: most backends need nothing reachable)
        """Check, before the bench writes anything, that the jobs can run (a cluster to reach is reachable)."""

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

    def run(self, out: Path, pretrain_jobs: Sequence[Job], runs: Sequence[RunJob], prior_paths: dict[str, str],
            verbose: int = 1) -> dict[Hashable, Any]:  # fmt: skip
        """Execute ``pretrain_jobs``, then each run once the prior it requires is in ``prior_paths`` (updated).

        Returns the runs' outcomes by :attr:`RunJob.key`.

        :param out: the bench folder (a backend may keep its own files there, e.g. Slurm's job logs).

        A failed pretraining skips the runs that need it; a failed run does not stop the others.
        """
        outcomes: dict[Hashable, Any] = {}
        waiting = list(runs)
        jobs: dict[Any, Job] = {}

        def submit(job: Job) -> None:
            jobs[self.submit(job)] = job
            if verbose >= 1:  # a scheduler may queue it: "submitted", not "started"
                what = "pretraining" if job.provides is not None else "submitted"
                print(f"  {job.title}: {what} ({_stamp()}; follow it in {job.log_path})", flush=True)

        def submit_ready() -> None:
            for spec in list(waiting):
                prior = spec.requires
                if prior is None or prior in prior_paths:
                    waiting.remove(spec)
                    submit(spec if prior is None else spec.with_prior(prior_paths[prior]))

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

    def _finished(self, job: Job, handle: Any, prior_paths: dict[str, str], waiting: list[RunJob],
                  outcomes: dict[Hashable, Any], verbose: int) -> None:  # fmt: skip
        """Record a finished job: a prior's artifact (or the runs it skips), or a run's outcome."""
        try:
            value, error = self.result(handle), None
        except Exception as exc:  # a dead worker, a lost node, or the job's own error
            value, error = None, f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
        prior = job.provides
        if prior is not None:
            if error is None:
                prior_paths[prior] = str(value)
                if verbose >= 1:
                    print(f"  {job.title}: {job.summary(value)}")
                return
            reason = f"pretraining the {prior} prior failed ({error}); see {job.log_path}"
            if verbose >= 1:
                print(f"  {reason}")
            for spec in [s for s in waiting if s.requires == prior]:
                outcomes[spec.key] = spec.skipped(reason)
                waiting.remove(spec)
            return
        run = cast("RunJob", job)  # a job that provides no prior is one of Backend.run's ``runs``
        outcome = value if error is None else run.failed(error)
        outcomes[run.key] = outcome
        if verbose >= 1:
            print(f"  {run.title}: {run.summary(outcome)}")
