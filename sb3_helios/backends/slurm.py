"""The ``slurm`` backend: each job a Slurm job submitted by submitit, requeued and resumed on timeout or preemption.

Needs the optional extra ``pip install -e ".[slurm]"``. Submit from a machine that has ``sbatch``
(a login node); the nodes must import this package and see the bench folder (shared storage).
submitit keeps its job files in ``OUT/slurm/`` (``%j_0_log.out`` / ``.err``: submitit's own
log; each run's output goes to ``OUT/logs/`` as on every backend). ``--slurm-cluster local``
runs the same jobs through submitit's local executor, on this machine (a rehearsal, and the tests).

Signals inside a job: Slurm's timeout / preemption signal (USR2, sent ``signal_delay_s``
before the time limit) saves the run with its replay buffer, then submitit's
checkpoint-and-requeue resubmits the same job, which resumes from that snapshot; SIGTERM
(``scancel``, the bench's own stop) saves the run and ends the job.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import submitit

from sb3_helios.backends.base import Backend, Job, execute, stop_is_not_cut_short
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import terminate_as_interrupt

CLUSTERS: tuple[str, ...] = ("slurm", "local")


class Preempted(KeyboardInterrupt):
    """The timeout / preemption signal, raised as a KeyboardInterrupt so that the run saves as on Ctrl-C."""


class SlurmJob(submitit.helpers.Checkpointable):
    """The callable submitit pickles: one :class:`Job`, which saves its run before submitit requeues it.

    ``checkpoint`` (inherited) resubmits the same job with the same spec: the job itself resumes
    from its run folder's snapshot, so there is no other state to hand over.
    """

    def __call__(self, job: Job) -> Any:
        requeue = signal.getsignal(submitit.JobEnvironment._usr_sig())  # submitit's checkpoint-and-requeue handler
        caught: list[tuple[int, Any]] = []

        def preempted(signum: int, frame: Any) -> None:
            signal.signal(signum, signal.SIG_IGN)  # one save; the requeue below is submitit's
            caught.append((signum, frame))
            raise Preempted(f"signal {signum}")

        signal.signal(submitit.JobEnvironment._usr_sig(), preempted)
        try:
            with terminate_as_interrupt():  # scancel's SIGTERM saves, anywhere in the job (submitit would ignore it)
                return execute(job)
        except Preempted:
            if not callable(requeue):
                raise
            requeue(*caught[0])  # calls self.checkpoint, dumps it, requeues the job and exits
            raise


class SlurmBackend(Backend):
    """Jobs as Slurm jobs (or submitit local jobs) of one run each.

    :param partition: the Slurm partition (None: the cluster's default).
    :param time: the time limit per job, in whole minutes; a run that reaches it is saved and requeued.
    :param cpus_per_task: CPUs per job; ``gpus_per_node``, ``mem_gb``: GPUs and memory per job.
    :param cluster: ``slurm``, or ``local`` (submitit's local executor, on this machine).
    :param params: other submitit / Slurm parameters, ``{"qos": "high", "account": "rl"}`` (``slurm_<key>``).
    :param max_timeouts: how often a job that reaches its time limit is requeued (preemptions are not counted).
    :param poll_s: seconds between job-state polls.
    """

    name = "slurm"

    def __init__(self, partition: str | None = None, time: int = 1440, cpus_per_task: int = 1, gpus_per_node: int = 0,
                 mem_gb: float | None = None, cluster: str = "slurm", params: dict[str, Any] | None = None,
                 max_timeouts: int = 3, poll_s: float = 10.0) -> None:  # fmt: skip
        if cluster not in CLUSTERS:
            raise HeliosError(f"unknown --slurm-cluster {cluster!r}; use {' or '.join(CLUSTERS)}")
        if cluster == "slurm" and shutil.which("sbatch") is None:
            raise HeliosError("--backend slurm: no Slurm here (sbatch not found); submit from a Slurm login node, "
                              "or pass --slurm-cluster local to run the jobs on this machine")  # fmt: skip
        for flag, value, low in (("--slurm-time", time, 1), ("--slurm-cpus-per-task", cpus_per_task, 1),
                                 ("--slurm-gpus-per-node", gpus_per_node, 0),
                                 ("--slurm-max-timeouts", max_timeouts, 0)):  # fmt: skip
            if not (float(value) == int(value) and int(value) >= low):
                raise HeliosError(f"{flag} must be a whole number >= {low}; got {value}")
        valid = sorted(submitit.SlurmExecutor._valid_parameters())  # submitit's own list of Slurm parameters
        unknown = sorted(set(params or {}) - set(valid))
        if unknown:
            raise HeliosError(f"--slurm-params: unknown key(s) {unknown}; submitit's Slurm parameters: {', '.join(valid)}")
        self.cluster, self.poll_s, self.max_timeouts = cluster, float(poll_s), int(max_timeouts)
        self.parameters: dict[str, Any] = {
            "name": "helios-bench", "timeout_min": int(time),
            "cpus_per_task": int(cpus_per_task), "gpus_per_node": int(gpus_per_node),
            **({"mem_gb": mem_gb} if mem_gb is not None else {}),
            **({"slurm_partition": partition} if partition else {}),
            **{f"slurm_{k}": v for k, v in (params or {}).items()},
        }  # fmt: skip
        self._make_executor(Path(tempfile.gettempdir()) / "helios-bench-slurm-check")  # bad parameters: refused now
        self._executor: Any = None

    def _make_executor(self, folder: Path) -> Any:
        executor = submitit.AutoExecutor(folder=folder, cluster=self.cluster, slurm_max_num_timeout=self.max_timeouts,
                                         local_max_num_timeout=self.max_timeouts)  # fmt: skip
        try:
            executor.update_parameters(**self.parameters)
        except (NameError, AssertionError, TypeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise HeliosError(f"--slurm-* options: {first}") from None
        return executor

    def describe(self) -> str:
        partition = self.parameters.get("slurm_partition", "default partition")
        where = "submitit's local executor" if self.cluster == "local" else f"Slurm ({partition})"
        return f"{where}, one job per run, {self.parameters['timeout_min']} min each"

    def open(self, out: Path, n_jobs: int) -> None:
        self._executor = self._make_executor(Path(out).resolve() / "slurm")

    def submit(self, job: Job) -> submitit.Job:
        return self._executor.submit(SlurmJob(), job)

    def wait(self, handles: Sequence[submitit.Job]) -> list[submitit.Job]:
        while True:
            done = [job for job in handles if job.done()]
            if done:
                return done
            time.sleep(self.poll_s)

    def result(self, handle: submitit.Job) -> Any:
        return handle.result()

    def stop(self, handles: Sequence[submitit.Job]) -> None:
        """SIGTERM every job (a queued one never starts, a running one saves its run), then wait for them to end.

        On Slurm that is ``scancel`` (SIGTERM, and SIGKILL after the cluster's ``KillWait``). The
        local executor's own cancel sends its controller SIGINT, which kills the job 1 s later,
        mid-save; its job id is the controller's pid, and SIGTERM there is passed on and waited for.
        """
        with stop_is_not_cut_short():
            for job in handles:
                if isinstance(job, submitit.LocalJob):
                    try:
                        os.kill(int(job.job_id), signal.SIGTERM)
                    except (ProcessLookupError, ValueError):
                        pass
                else:
                    job.cancel(check=False)
            deadline = time.monotonic() + 600
            while any(not job.done() for job in handles) and time.monotonic() < deadline:
                time.sleep(min(self.poll_s, 1.0))
