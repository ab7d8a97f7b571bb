"""The episode pool every scripted collector shares: episode i played from ``episode_seed(seed, i)``, in index order.

The result does not depend on the number of worker processes: each episode is played from its own
seed in a fresh draw, and the episodes come back in index order (``Pool.imap``).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from typing import Any

from sb3_helios.common.io import die_with_parent

#: ``make_env(config)``: the env a worker plays on; ``play(env, index, seed, config)``: one episode.
#: Both module-level functions, so a spawned worker can import them.
EnvMaker = Callable[[Any], Any]
EpisodePlayer = Callable[[Any, int, int, Any], Any]

_WORKER: dict[str, Any] = {}


def _worker_init(make_env: EnvMaker, play: EpisodePlayer, config: Any) -> None:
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
        _worker_init(make_env, play, config)
        for job in jobs:
            yield _worker_run(job)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_worker_init, initargs=(make_env, play, config)) as pool:
        yield from pool.imap(_worker_run, jobs, chunksize=1)
