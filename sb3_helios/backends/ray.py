"""The ``ray`` backend: each job a Ray task, on a local Ray instance or a cluster (``--ray-address auto``).

Needs the optional extra ``pip install -e ".[ray]"``. On a cluster, every node must import this
package (installed in the same environment) and see the bench folder (shared storage): a run
writes its run folder, log and ``evaluations.csv`` under it, where the report reads them.
A task whose worker dies (a lost node, the OOM killer) is retried by Ray, and resumes from its
run folder's last snapshot.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import ray

from sb3_helios.backends.base import Backend, Job, execute, stop_is_not_cut_short
from sb3_helios.common.errors import HeliosError


def _execute(job: Job) -> Any:
    """The task body: :meth:`Job.execute` (Ray's own KeyboardInterrupt on ``ray.cancel`` saves the run)."""
    return execute(job)


def check_address(address: str | None) -> None:
    """Refuse a ``--ray-address`` that is none of Ray's forms (``auto``, ``local``, ``host:port``, ``ray://host:port``)."""
    if address is None or address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    bracketed = host.startswith("[") and host.endswith("]")  # an IPv6 host: [::1]:6379
    if not sep or not host or (":" in host and not bracketed) or not port.isdigit() or not 0 < int(port) < 65536:
        raise HeliosError(f"--ray-address {address!r} is not auto, local, HOST:PORT or ray://HOST:PORT "
                          "(e.g. 10.0.0.5:6379); fix it or leave it out for a local Ray instance")  # fmt: skip


class RayBackend(Backend):
    """Jobs as Ray tasks of ``num_cpus`` CPUs (and ``num_gpus`` GPUs) each.

    :param address: a running cluster (``auto``, ``ray://host:10001``, ``host:6379``); None starts a
        local Ray instance of ``workers * num_cpus`` CPUs for this bench and shuts it down after.
    :param num_cpus: CPUs reserved per run (its torch threads are ``--num-threads``).
    :param num_gpus: GPUs reserved per run (0: none; fractions share one).
    :param workers: runs at a time on a local instance (a cluster's resources decide there).
    :param max_retries: how often Ray reruns a job whose worker died.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: float = 1, num_gpus: float = 0, workers: int = 2,
                 max_retries: int = 3) -> None:  # fmt: skip
        for flag, value, low in (("--ray-num-cpus", num_cpus, 0), ("--ray-num-gpus", num_gpus, 0), ("--workers", workers, 1)):
            if not float(value) >= low or (flag == "--ray-num-cpus" and float(value) <= 0):
                raise HeliosError(f"{flag} must be {'> 0' if flag == '--ray-num-cpus' else f'>= {low}'}; got {value}")
        check_address(address)
        self.address, self.num_cpus, self.num_gpus = address, float(num_cpus), float(num_gpus)
        self.workers, self.max_retries = int(workers), int(max_retries)
        self._started = False
        self._task: Any = None

    def describe(self) -> str:
        local = f"a local Ray instance of {self.workers * self.num_cpus:g} CPU(s)"
        where = f"the Ray cluster at {self.address}" if self.address else local
        return f"{where}, {self.num_cpus:g} CPU(s)" + (f" and {self.num_gpus:g} GPU(s)" if self.num_gpus else "") + " per run"

    def preflight(self) -> None:
        """Connect to a ``--ray-address`` cluster now: an unreachable one is refused before the bench writes anything."""
        if self.address:
            self._connect()

    def open(self, out: Path, n_jobs: int) -> None:
        self._connect()
        self._task = ray.remote(_execute)

    def _connect(self) -> None:
        """``ray.init`` once: the cluster at ``address``, else a local instance of ``workers`` runs' CPUs."""
        if ray.is_initialized():
            return
        kwargs: dict[str, Any] = {"address": self.address} if self.address else {
            "num_cpus": self.workers * self.num_cpus, "include_dashboard": False}  # fmt: skip
        try:
            ray.init(log_to_driver=False, configure_logging=False, **kwargs)
        except ConnectionError as exc:
            raise HeliosError(f"--ray-address {self.address}: {exc}; start the cluster (`ray start --head`) "
                              "or leave --ray-address out for a local Ray instance") from None  # fmt: skip
        self._started = True

    def submit(self, job: Job) -> ray.ObjectRef:
        options = {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus, "max_retries": self.max_retries}
        return self._task.options(name=job.name, **options).remote(job)

    def wait(self, handles: Sequence[ray.ObjectRef]) -> list[ray.ObjectRef]:
        done, _ = ray.wait(list(handles), num_returns=1)
        return done

    def result(self, handle: ray.ObjectRef) -> Any:
        try:
            return ray.get(handle)
        except ray.exceptions.RayTaskError as exc:  # the job's own exception, not Ray's wrapper and its traceback
            if isinstance(exc.cause, Exception):
                raise exc.cause from None
            raise

    def stop(self, handles: Sequence[ray.ObjectRef]) -> None:
        """``ray.cancel`` each job (a queued one never starts, a running one gets KeyboardInterrupt and saves), then wait."""
        with stop_is_not_cut_short():
            for handle in handles:
                ray.cancel(handle)
            if handles:
                ray.wait(list(handles), num_returns=len(handles))  # a running task resolves once it has saved

    def close(self) -> None:
        if self._started:
            ray.shutdown()
            self._started = False
