"""Where a collected Minari dataset goes and how it is written and read back, for every domain's collector.

``out`` is either a Minari id (``namespace/name-vN``: the dataset goes to
``$MINARI_DATASETS_PATH/<id>/data`` and loads with ``minari.load_dataset(id)``) or a filesystem path
(anything that is not such an id: absolute, ``./x``, or without the ``-vN`` suffix: a directory holding
``data/`` that loads with ``minari.MinariDataset(Path(out) / "data")``, or :func:`load_collected`).
A collection is built in a staging folder beside its destination (:func:`staging_dir`) and moved
onto it only once complete (:func:`install_dataset`), so an interrupted one never leaves half a dataset.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import sys
import uuid
from pathlib import Path
from typing import Any

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import _pid_alive
from sb3_helios.common.validate import check_output_dir

#: The collection's summary, beside ``data/`` (with ``checksums.sha256``).
SUMMARY_FILENAME = "collect_summary.json"
#: ``namespace/name-vN``; relative paths that look like this need a ``./`` prefix.
_ID_RE = re.compile(r"^[A-Za-z0-9_][-_\w]*(/[-_\w]+)*-v\d+$")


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


def episode_buffer(episode: Any) -> Any:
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
