"""The episode pool every scripted collector shares: episode i played from ``episode_seed(seed, i)``, in index order.

The result does not depend on the number of worker processes: each episode is played from its own
seed in a fresh draw, and the episodes come back in index order (``Pool.imap``). The pool's progress
shows as a rich bar on a terminal and as plain lines elsewhere (:func:`progress_bar`).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from sb3_helios.common.io import die_with_parent

#: ``make_env(config)``: the env a worker plays on; ``play(env, index, seed, config)``: one episode.
#: Both module-level functions, so a spawned worker can import them.
EnvMaker = Callable[[Any], Any]
EpisodePlayer = Callable[[Any, int, int, Any], Any]

_WORKER: dict[str, Any] = {}


def _worker_init(make_env: EnvMaker, play: EpisodePlayer, config: Any) -> None:
    """A pool worker's start: Ctrl-C is the parent's to handle (see :func:`_spawned_without_ctrl_c`), then the env."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _load_player(make_env, play, config)


def _load_player(make_env: EnvMaker, play: EpisodePlayer, config: Any) -> None:
    import warnings

    warnings.filterwarnings("ignore")
    die_with_parent()
    _WORKER.update(env=make_env(config), play=play, config=config)


def _worker_run(job: tuple[int, int]) -> Any:
    index, seed = job
    return _WORKER["play"](_WORKER["env"], index, seed, _WORKER["config"])


def generate_in_order(make_env: EnvMaker, play: EpisodePlayer, jobs: list[tuple[int, int]], config: Any,
                      workers: int = 1) -> Iterator[Any]:  # fmt: skip
    """Yield ``play``'s episode of each ``(index, seed)`` job, in the jobs' order, in ``workers`` spawned processes (1: here)."""
    if workers <= 1:
        _load_player(make_env, play, config)  # (here: Ctrl-C stays this process's)
        for job in jobs:
            yield _worker_run(job)
        return
    ctx = mp.get_context("spawn")
    pool = None
    try:
        with _spawned_without_ctrl_c():
            pool = ctx.Pool(workers, initializer=_worker_init, initargs=(make_env, play, config))
        yield from pool.imap(_worker_run, jobs, chunksize=1)
    finally:  # on Ctrl-C too: the workers never took it, so none died holding the pool's queue lock
        if pool is not None:
            pool.terminate()
            pool.join()


@contextlib.contextmanager
def _spawned_without_ctrl_c() -> Iterator[None]:
    """Ignore SIGINT while the workers are spawned: they inherit the ignored signal and Python keeps it so (it installs
    its KeyboardInterrupt handler only over the default), so a Ctrl-C sent to the whole process group reaches the
    parent alone, even while a worker still imports, and the parent stops the pool. (A worker that took Ctrl-C itself
    printed a traceback, and one that died holding the pool's queue lock could hang the parent's shutdown.) A Ctrl-C
    in the milliseconds the workers take to start is lost; the next one stops the collection."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():  # (only the main thread may set handlers)
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def episode_seed(seed: int, index: int) -> int:
    """Reset seed of episode ``index`` of a collection with ``seed`` (independent of workers)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0] & 0x7FFFFFFF)


def progress_bar(enabled: bool, total: int) -> Any:
    """A rich progress bar on a terminal, plain progress lines elsewhere (a log file, a pipe), or a null context."""
    if not enabled:
        return contextlib.nullcontext(None)
    if not sys.stdout.isatty():
        return PlainProgress(total)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )


class PlainProgress:
    """The progress bar's calls as a flushed line every ~10 % of the episodes: rich draws a bar off a terminal only at its end."""

    def __init__(self, total: int) -> None:
        self.total, self.done, self.every = int(total), 0, max(1, -(-int(total) // 10))
        self.start = time.perf_counter()

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(self, *exc: Any) -> None:
        return None

    def add_task(self, description: str, total: int) -> int:
        """The one task's id (the bar's interface; the total is the one given at construction)."""
        return 0

    def update(self, task_id: int, advance: int = 1, description: str = "collecting") -> None:
        """Count ``advance`` more episodes; print a line at each tenth of the total and at the end."""
        self.done += advance
        if self.done % self.every == 0 or self.done == self.total:
            elapsed = time.perf_counter() - self.start
            print(f"{description}: {self.done}/{self.total} episodes, {elapsed:.0f} s", flush=True)
