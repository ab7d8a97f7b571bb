"""The ``local`` backend (the default): ``workers`` spawned worker processes on this machine."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_helios.backends.base import Backend, Job, execute, stop_is_not_cut_short
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import die_with_parent


class LocalBackend(Backend):
    """Jobs in a pool of ``workers`` spawned processes (torch and MuJoCo do not survive fork), each dying with this one.

    :param workers: jobs at a time.
    """

    name = "local"

    def __init__(self, workers: int = 2) -> None:
        if int(workers) < 1:
            raise HeliosError(f"--workers must be >= 1; got {workers}")
        self.workers = int(workers)
        self._pool: cf.ProcessPoolExecutor | None = None

    def describe(self) -> str:
        return f"{self.workers} worker process(es)"

    def open(self, out: Path, n_jobs: int) -> None:
        context = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(max(1, min(self.workers, n_jobs)), mp_context=context, initializer=die_with_parent)

    def submit(self, job: Job) -> cf.Future:
        assert self._pool is not None, "open() first"
        return self._pool.submit(execute, job)

    def wait(self, handles: Sequence[cf.Future]) -> list[cf.Future]:
        done, _ = cf.wait(handles, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future) -> Any:
        return handle.result()

    def stop(self, handles: Sequence[cf.Future]) -> None:
        """Have every worker save its run, and wait for them.

        A terminal's Ctrl-C reaches the workers too, but ``kill <pid>`` or ``kill -INT <pid>`` reaches
        this process only, and ``timeout -s INT`` signals this process a moment before its group: so
        the interrupt is always passed on (SIGTERM; a worker takes the first of the two signals and
        ignores the rest while it saves, :func:`~sb3_helios.common.io.terminate_as_interrupt`). A
        job the pool had queued ahead of a busy worker ends at once in it, unstarted (the benchmark's
        jobs refuse to start in a worker that was interrupted). Further signals to this process are ignored
        until the workers are done (a cut-short wait left them saving into closed pipes, and lost
        their runs); only a Ctrl-C after :data:`~sb3_helios.common.io.REPEAT_GRACE_S` stops waiting.
        """
        if self._pool is None:
            return
        with stop_is_not_cut_short():
            for child in multiprocessing.active_children():
                with contextlib.suppress(OSError):
                    child.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
