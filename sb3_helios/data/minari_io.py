"""Where a collected Minari dataset goes and how it is written and read back, for every domain's collector.

``out`` is either a Minari id (``namespace/name-vN``: the dataset goes to
``$MINARI_DATASETS_PATH/<id>/data`` and loads with ``minari.load_dataset(id)``) or a filesystem path
(anything that is not such an id: absolute, ``./x``, or without the ``-vN`` suffix: a directory holding
``data/`` that loads with ``minari.MinariDataset(Path(out) / "data")``, or :func:`load_collected`).
A collection is built in a staging folder beside its destination (:func:`staging_dir`) and moved
onto it only once complete (:func:`install_dataset`), so an interrupted one never leaves half a dataset;
:func:`write_play_dataset` does all of it for a collector's episodes.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import sys
import time
import uuid
from collections.abc import Callable, Generator, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import _pid_alive, temporary_env
from sb3_helios.common.validate import check_output_dir
from sb3_helios.data.minari_data import write_checksums
from sb3_helios.data.play_pool import progress_bar

if TYPE_CHECKING:
    import gymnasium as gym

#: The collection's summary, beside ``data/`` (with ``checksums.sha256``).
SUMMARY_FILENAME = "collect_summary.json"
#: ``namespace/name-vN``; relative paths that look like this need a ``./`` prefix.
_ID_RE = re.compile(r"^[A-Za-z0-9_][-_\w]*(/[-_\w]+)*-v\d+$")
#: The author fields of every dataset the collectors write.
AUTHOR = "sb3-helios"
AUTHOR_EMAIL = "sb3-helios@users.noreply.github.com"


class PlayStats(Protocol):
    """A collector's running counts: one :meth:`add` an episode, then its :meth:`summary`."""

    steps: int  #: steps added so far (shown on the progress bar)

    def add(self, ep: Any) -> None:
        """Count one written episode."""

    def summary(self, wall: float, extra: dict[str, Any]) -> dict[str, Any]:
        """The collection's summary: ``extra`` first, then the counts and ``wall`` (seconds)."""


def is_dataset_id(out: str) -> bool:
    """Whether ``out`` names a Minari id (``namespace/name-vN``) rather than a path."""
    out = str(out)
    return bool(_ID_RE.fullmatch(out)) and not out.startswith((".", "/", "~"))


def resolve_output(out: str | os.PathLike) -> tuple[str, Path, bool]:
    """(dataset id stored in the metadata, dataset directory holding ``data/``, is a Minari id)."""
    from minari.storage.datasets_root_dir import get_dataset_path

    out = str(out)
    if is_dataset_id(out):
        return out, Path(get_dataset_path(out)), True
    path = Path(out).expanduser().resolve()
    name = re.sub(r"[^-_\w]", "-", path.name) or "play"
    if not re.search(r"-v\d+$", name):
        name += "-v0"
    return f"helios/{name}", path, False


def dataset_exists(path: Path) -> bool:
    """Whether ``path`` holds a Minari dataset (``data/metadata.json``)."""
    return (path / "data" / "metadata.json").is_file()


def load_collected(out: str | os.PathLike) -> Any:
    """Load a dataset a collector wrote, from its id or directory."""
    import minari

    _, path, is_id = resolve_output(out)
    if not dataset_exists(path):
        raise HeliosError(f"no dataset at {path}; run `helios-sb3 collect --out {out}` first")
    return minari.load_dataset(str(out)) if is_id else minari.MinariDataset(path / "data")


def prepare_output(out: str | os.PathLike, force: bool) -> tuple[str, Path, bool]:
    """:func:`resolve_output` of ``out``, refused in one line before any work if it cannot take a new dataset."""
    dataset_id, final, is_id = resolve_output(out)
    check_output_dir(final, "--out")  # a file in the way or an unwritable place
    if final.exists():
        if dataset_exists(final):
            if not force:
                raise HeliosError(f"{out} already holds a dataset ({final}); pass --force to overwrite it")
        elif final.is_file() or any(final.iterdir()):
            raise HeliosError(f"{final} exists and is not a dataset directory; choose a new or empty directory")
    return dataset_id, final, is_id


def staging_dir(final: Path) -> Path:
    """A new staging folder beside ``final``, named by this process so a later collection can clean it up if it dies."""
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(final)
    return final.parent / f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def remove_stale_tmp(final: Path) -> list[Path]:
    """Remove the staging folders beside ``final`` of collections whose process is gone (killed, crashed); returns them.

    A collection builds its dataset in ``.<name>.tmp-<pid>-<hex>`` and removes it itself, unless it
    is killed outright; a folder whose process still runs is another collection at work and is kept.
    """
    pattern = re.compile(rf"^\.{re.escape(final.name)}\.tmp-(?P<pid>\d+)-[0-9a-f]{{8}}$")
    removed = []
    for child in sorted(final.parent.iterdir()) if final.parent.is_dir() else ():
        match = pattern.match(child.name)
        if match is None or not child.is_dir() or int(match["pid"]) == os.getpid() or _pid_alive(int(match["pid"])):
            continue
        shutil.rmtree(child, ignore_errors=True)
        removed.append(child)
        print(f"warning: removed {child}, left by a collection (process {match['pid']}) that did not finish",
              file=sys.stderr, flush=True)  # fmt: skip
    return removed


def install_dataset(tmp_dataset: Path, final: Path) -> None:
    """Move the finished dataset onto ``final``, replacing an old one only now."""
    old = None
    if final.exists():
        old = final.parent / f".{final.name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(final, old)
    os.replace(tmp_dataset, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def ensure_namespace(dataset_id: str) -> None:
    """Create the local Minari namespace of ``dataset_id`` if it has one that does not exist yet."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is not None and namespace not in list_local_namespaces():
        with contextlib.suppress(ValueError):
            create_namespace(namespace, description="sb3-helios datasets")


@dataclass
class PlayedEpisode:
    """One scripted episode as Minari stores it; a collector's episode class adds what its script did."""

    index: int
    seed: int
    observations: dict[str, Any]
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray]

    @property
    def steps(self) -> int:
        """Actions taken (one fewer than the observations)."""
        return int(len(self.actions))


def episode_buffer(episode: PlayedEpisode) -> Any:
    """Minari's ``EpisodeBuffer`` of a played episode (its ``index``, ``seed``, observations, actions, ... and infos)."""
    from minari.data_collector import EpisodeBuffer

    return EpisodeBuffer(
        id=episode.index,
        seed=episode.seed,
        observations=episode.observations,
        actions=episode.actions,
        rewards=episode.rewards,
        terminations=episode.terminations,
        truncations=episode.truncations,
        infos=episode.infos,
    )


def check_collect_counts(episodes: int, workers: int) -> None:
    """Refuse a collection of no episodes or no workers in one line, before any other check."""
    if int(episodes) <= 0:
        raise HeliosError(f"--episodes must be > 0, got {episodes}")
    if int(workers) <= 0:
        raise HeliosError(f"--workers must be > 0, got {workers}")


def write_play_dataset(
    out: str | os.PathLike,
    *,
    force: bool,
    make_env: Callable[[], gym.Env],
    make_eval_env: Callable[[], gym.Env] | None = None,
    code_permalink: str,
    algorithm_name: str,
    description: str,
    requirements: Sequence[str],
    episodes: Iterable[Any],
    total: int,
    episode_metadata: Callable[[Any], dict[str, Any]],
    stats: PlayStats,
    summary_fields: Mapping[str, Any],
    progress: bool,
    progress_description: str,
) -> dict[str, Any]:
    """Write a collector's played episodes as a Minari dataset at ``out``, with its summary and checksums.

    The dataset is built in a staging folder and installed on ``out`` only once complete; ``out`` is
    refused (:func:`prepare_output`) before any env is made. Nothing is printed but the progress.

    :param out: a Minari id (under ``MINARI_DATASETS_PATH``) or a directory path.
    :param force: replace an existing dataset at ``out``.
    :param make_env: the env the episodes are played on (its spaces and spec go in the metadata); closed at the end.
    :param make_eval_env: the env whose spec is the dataset's eval env (default: ``make_env``'s); closed at the end.
    :param code_permalink: Minari metadata: where the collector's code is.
    :param algorithm_name: Minari metadata: how the episodes are played.
    :param description: Minari metadata: what the dataset holds.
    :param requirements: Minari metadata: the packages the env needs.
    :param episodes: the episodes in index order (each with ``index``, ``seed``, see :func:`episode_buffer`);
        iterated only once ``out`` is accepted.
    :param total: number of episodes (the progress bar's total).
    :param episode_metadata: an episode's attributes in the dataset (``storage.get_episode_metadata``).
    :param stats: counts each written episode and makes the summary.
    :param summary_fields: the summary's fields after ``dataset_id``, ``path`` and ``loaded_by`` (seed, workers, config, ...).
    :param progress: show a progress bar (off a terminal: a line every ~10 % of the episodes).
    :param progress_description: the progress bar's label until the first episode is written.
    :return: the summary (also saved as ``collect_summary.json`` beside ``data/``).
    """
    dataset_id, final, is_id = prepare_output(out, force)

    import minari

    env = make_env()
    eval_env, tmp_root = None, None
    start = time.perf_counter()
    try:  # from the first env on, every exit closes what was made and removes the staging folder
        eval_env = None if make_eval_env is None else make_eval_env()
        tmp_root = staging_dir(final)
        with temporary_env("MINARI_DATASETS_PATH", str(tmp_root)):
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                [],
                env=env,
                eval_env=(env if eval_env is None else eval_env).spec,
                author=AUTHOR,
                author_email=AUTHOR_EMAIL,
                code_permalink=code_permalink,
                algorithm_name=algorithm_name,
                description=description,
                requirements=list(requirements),
            )
            storage = dataset.storage
            tmp_dataset = tmp_root / dataset_id
        with progress_bar(progress, total) as prog:
            task_id = prog.add_task(progress_description, total=total) if prog else None
            for ep in episodes:
                storage.update_episodes([episode_buffer(ep)])
                storage.update_episode_metadata([episode_metadata(ep)], [ep.index])
                stats.add(ep)
                if prog:
                    prog.update(task_id, advance=1, description=f"collecting ({stats.steps} steps)")
        wall = time.perf_counter() - start
        extra = {"dataset_id": dataset_id, "path": str(final), "loaded_by": "id" if is_id else "path", **summary_fields}
        summary = stats.summary(wall, extra)
        (tmp_dataset / SUMMARY_FILENAME).write_text(json.dumps(summary, indent=2))
        write_checksums(tmp_dataset)  # verified by every load: a damaged copy is refused, not trained on
        install_dataset(tmp_dataset, final)
    finally:
        if isinstance(episodes, Generator):  # a worker pool's generator: its workers stop now, not when collected
            episodes.close()
        env.close()
        if eval_env is not None:
            eval_env.close()
        if tmp_root is not None:
            shutil.rmtree(tmp_root, ignore_errors=True)
    if is_id:
        ensure_namespace(dataset_id)
    return summary
