"""Minari play data for Phase I: loading, validation, the episode split and skill windows.

A skill window is ``L + 1`` consecutive states ``s_0..s_L`` and the ``L`` actions
``a_0..a_{L-1}`` between them, always inside one episode. :class:`SkillWindows` is the one
place that turns episodes into windows; it samples them like the reference (an episode
uniformly, then a start uniformly) from a seeded ``torch.Generator``.

Wherever a dataset is accepted, a list of datasets is too: their episodes are concatenated
(for example play data plus a few demonstrations of new tasks). ``minari.combine_datasets``
cannot do this for kitchen data, since it refuses datasets whose env specs (task lists) differ.

What is loaded is checked: a dataset written by ``helios-sb3 collect`` carries the sha256 of its
files (:data:`CHECKSUM_NAME` beside ``data/``), verified on every load; any dataset's episodes
must be finite, of its spaces' sizes, of sane magnitude and inside its action space
(:func:`check_episode`), and a file that cannot be read is a one-line error, not a traceback.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_helios.common.errors import HeliosError


@dataclass
class Episodes:
    """Episodes of a dataset as float32 arrays in memory.

    :param observations: per episode, states of shape (T_e + 1, obs_dim).
    :param actions: per episode, actions of shape (T_e, action_dim).
    :param episode_ids: the dataset's id of each episode (for messages).
    :param dataset_id: the Minari id (or path) the episodes came from.
    """

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    episode_ids: list[int]
    dataset_id: str
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def obs_dim(self) -> int:
        return int(self.observations[0].shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions[0].shape[1])

    @property
    def n_steps(self) -> int:
        """Total number of transitions (actions)."""
        return int(sum(len(a) for a in self.actions))

    @property
    def sources(self) -> dict[str, Any]:
        """For artifacts' metadata: the ``env_id`` the data records and, for several datasets, ``datasets`` and
        ``episodes_per_dataset``."""
        return {key: self.info[key] for key in ("env_id", "datasets", "episodes_per_dataset") if self.info.get(key)}

    def subset(self, indices: np.ndarray | list[int]) -> "Episodes":
        """The episodes at ``indices`` (positions, not dataset ids)."""
        idx = [int(i) for i in indices]
        return Episodes(
            [self.observations[i] for i in idx],
            [self.actions[i] for i in idx],
            [self.episode_ids[i] for i in idx],
            self.dataset_id,
            dict(self.info),
        )

    def obs_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and std of all stored states (float32)."""
        obs = np.concatenate(self.observations, axis=0).astype(np.float64)
        return obs.mean(axis=0).astype(np.float32), obs.std(axis=0).astype(np.float32)


#: Beside a collected dataset's ``data/``: the sha256 of each file in it at collect time, in
#: ``sha256sum`` format (``sha256sum -c checksums.sha256`` in the dataset directory checks it too).
CHECKSUM_NAME = "checksums.sha256"
#: Observations or actions larger than this in magnitude are damage (a flipped exponent), not data.
MAX_MAGNITUDE = 1e6
#: How far (a fraction of the bounds' width, at least 1) an action may lie outside its space's bounds.
ACTION_SLACK = 1e-3
_DAMAGED_FIX = "the file is damaged or not this dataset's: recreate it (`helios-sb3 collect --force`) or download it again"


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 hex digest of a file, read in 1 MiB blocks (a ~100 MB dataset takes ~0.3 s)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checksums(dataset_dir: str | os.PathLike) -> Path:
    """Record the sha256 of every file under ``dataset_dir/data`` beside it, so that a load can tell a damaged copy."""
    root = Path(dataset_dir)
    files = sorted(path for path in (root / "data").rglob("*") if path.is_file())
    record = root / CHECKSUM_NAME
    record.write_text("".join(f"{file_sha256(path)}  {path.relative_to(root).as_posix()}\n" for path in files))
    return record


def verify_checksums(data_path: str | os.PathLike, dataset_id: str) -> None:
    """Refuse a dataset whose files differ from the sha256 recorded at collect time; one without a record loads as before."""
    root = Path(data_path).parent
    record = root / CHECKSUM_NAME
    if not record.is_file():
        return
    fix = f"recreate the dataset (`helios-sb3 collect --force`), or delete {str(record)!r} if it was changed on purpose"
    for line in record.read_text().splitlines():
        digest, _, name = line.partition("  ")
        if len(digest) != 64 or not name:
            raise HeliosError(f"dataset {dataset_id!r}: {str(record)!r} is not a sha256sum record ({line[:40]!r}); {fix}")
        path = root / name
        if not path.is_file():
            raise HeliosError(f"dataset {dataset_id!r}: {str(path)!r}, listed in {CHECKSUM_NAME}, is missing; {fix}")
        if file_sha256(path) != digest:
            raise HeliosError(
                f"dataset {dataset_id!r}: {str(path)!r} does not match the sha256 recorded when it was collected "
                f"(damaged or changed since); {fix}"
            )


def _box_size(space: Any, key: str | None = None) -> tuple[int | None, np.ndarray | None, np.ndarray | None]:
    """(size, flat low, flat high) of a Box space (``space[key]`` of a Dict space); Nones where it is none."""
    import gymnasium as gym

    if key is not None and isinstance(space, gym.spaces.Dict):
        space = space.spaces.get(key)
    if not isinstance(space, gym.spaces.Box):
        return None, None, None
    return int(np.prod(space.shape)), space.low.astype(np.float64).reshape(-1), space.high.astype(np.float64).reshape(-1)


def _check_sizes(obs: np.ndarray, act: np.ndarray, ds: Any, obs_key: str | None, dataset_id: str, eid: int) -> None:
    """An episode's observation and action widths must be its dataset's spaces' sizes (a damaged file can differ)."""
    obs_size, _, _ = _box_size(getattr(ds, "observation_space", None), obs_key)
    act_size, _, _ = _box_size(getattr(ds, "action_space", None))
    for what, size, array in (("observations", obs_size, obs), ("actions", act_size, act)):
        if size is not None and array.shape[1] != size:
            raise HeliosError(
                f"episode {eid} of {dataset_id!r} has {array.shape[1]}-D {what} but its space has {size}; {_DAMAGED_FIX}"
            )


def check_episode(obs: np.ndarray, act: np.ndarray, action_space: Any, dataset_id: str, eid: int) -> None:
    """Refuse an episode that cannot be real data (NaN/inf, values of absurd magnitude); warn of actions outside their space.

    A few overwritten bytes of a file without a checksum show up here (an observation of 2.5e29).
    Actions beyond their space's bounds (by more than :data:`ACTION_SLACK` of their width, rounding)
    get a warning, not a refusal: replayed teleoperation data may hold them, and the env clips.
    """
    for what, array in (("observations", obs), ("actions", act)):
        if not np.isfinite(array).all():
            raise HeliosError(f"episode {eid} of {dataset_id!r} has NaN/inf {what}; clean or regenerate the dataset")
        peak = float(np.abs(array).max()) if array.size else 0.0
        if peak > MAX_MAGNITUDE:
            step = int(np.argmax(np.abs(array).max(axis=1)))
            raise HeliosError(
                f"episode {eid} of {dataset_id!r} has {what} of {peak:.3g} in magnitude at step {step} "
                f"(more than {MAX_MAGNITUDE:.0e}); {_DAMAGED_FIX}"
            )
    _, low, high = _box_size(action_space)
    if low is None or high is None or act.shape[1] != len(low):
        return
    width = np.where(np.isfinite(high - low), np.maximum(high - low, 1.0), 1.0)
    excess = np.maximum(low - act, act - high) - ACTION_SLACK * width
    if (excess > 0).any():
        step, dim = np.unravel_index(int(np.argmax(excess)), excess.shape)
        warnings.warn(
            f"episode {eid} of {dataset_id!r} has action {act[step, dim]:.4g} at step {step} (dimension {dim}) outside "
            f"its action space's [{low[dim]:g}, {high[dim]:g}] ({int((excess > 0).sum())} value(s)); the env clips them, "
            "but a damaged file can look like this too",
            stacklevel=2,
        )


def _resolve_minari_dataset(dataset: Any) -> Any:
    """Open ``dataset`` (a Minari id, a dataset directory, or a ``MinariDataset``)."""
    import minari

    if isinstance(dataset, minari.MinariDataset):
        return dataset
    if not isinstance(dataset, (str, os.PathLike)):
        raise HeliosError(f"dataset must be a Minari id or a path, not {type(dataset).__name__}")
    text = os.fspath(dataset)
    path = Path(text).expanduser()
    if path.exists():
        # Accept both the dataset root `<dir>` and its `<dir>/data` folder.
        for candidate in (path / "data", path):
            if (candidate / "metadata.json").is_file():
                try:
                    return minari.MinariDataset(str(candidate))
                except Exception as exc:  # minari raises ValueError/OSError/KeyError for bad files
                    raise HeliosError(
                        f"{text!r} holds a damaged Minari dataset ({type(exc).__name__}: {exc}); recreate it with `helios-sb3 collect`"
                    ) from None
        raise HeliosError(
            f"{text!r} is not a Minari dataset (no data/metadata.json inside); pass a dataset directory or a Minari id"
        )
    root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
    try:
        return minari.load_dataset(text)
    except FileNotFoundError:
        raise HeliosError(
            f"Minari dataset {text!r} not found under {root}; create it with `helios-sb3 collect` "
            "or pass --dataset PATH to a dataset directory"
        ) from None
    except Exception as exc:  # malformed ids, damaged metadata
        raise HeliosError(f"cannot load Minari dataset {text!r}: {type(exc).__name__}: {exc}") from None


def dataset_env_id(dataset: Any) -> str | None:
    """The env id a Minari dataset records (its ``env_spec``; None when it records none or cannot be opened)."""
    try:
        return _env_id(_resolve_minari_dataset(dataset))
    except HeliosError:
        return None


def _flat_array(values: Any, obs_key: str | None, what: str, episode_id: int) -> np.ndarray:
    """The (T, D) float32 array of an episode's observations or actions."""
    if isinstance(values, dict) and obs_key is None:
        raise HeliosError(f"episode {episode_id}: {what} are a dict; Phase I needs flat action vectors")
    if isinstance(values, dict):
        if obs_key not in values:
            raise HeliosError(
                f"episode {episode_id}: {what} are a dict without key {obs_key!r} (keys: {sorted(values)}); set data.obs_key"
            )
        values = values[obs_key]
        if isinstance(values, dict):
            raise HeliosError(
                f"episode {episode_id}: {what}[{obs_key!r}] is a nested dict; set data.obs_key to a vector entry"
            )
    array = np.asarray(values)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or not np.issubdtype(array.dtype, np.number):
        raise HeliosError(
            f"episode {episode_id}: {what} have shape {array.shape} ({array.dtype}); Phase I needs flat numeric vectors"
        )
    return np.ascontiguousarray(array, dtype=np.float32)


def is_several(dataset: Any) -> bool:
    """Whether ``dataset`` is a list of datasets (rather than one id, path or ``MinariDataset``)."""
    return isinstance(dataset, (list, tuple))


def dataset_arg(values: str | Sequence[str] | None) -> str | list[str] | None:
    """``--dataset A [B ...]`` from the command line: one dataset as itself, several as a list."""
    if values is None or isinstance(values, str):
        return values
    return values[0] if len(values) == 1 else list(values)


def dataset_record(dataset: Any) -> str | list[str]:
    """How runs record their data (``args.yml``, checkpoints, ``bench.yml``): a directory's absolute path, else the
    Minari id; several datasets as a list of those (a list of one as that one, as ``dataset_arg`` gives it)."""
    if is_several(dataset):
        return dataset_record(dataset[0]) if len(dataset) == 1 else [dataset_record(d) for d in dataset]  # type: ignore[misc]
    if isinstance(dataset, (str, os.PathLike)):
        path = Path(dataset).expanduser()
        return str(path.resolve()) if path.is_dir() else os.fspath(dataset)
    spec = getattr(dataset, "spec", None)
    return str(getattr(spec, "dataset_id", None) or dataset)


def _concatenate(parts: list[Episodes]) -> Episodes:
    """One :class:`Episodes` of several datasets' episodes, in the order given; their sizes must agree."""
    first = parts[0]
    for other in parts[1:]:
        if (other.obs_dim, other.action_dim) != (first.obs_dim, first.action_dim):
            raise HeliosError(
                f"dataset {other.dataset_id!r} has {other.obs_dim}-D observations and {other.action_dim}-D actions, "
                f"{first.dataset_id!r} {first.obs_dim}-D and {first.action_dim}-D: pass datasets of one environment"
            )
    return Episodes(
        [o for part in parts for o in part.observations],
        [a for part in parts for a in part.actions],
        [i for part in parts for i in part.episode_ids],
        " + ".join(part.dataset_id for part in parts),
        {
            "skipped_episodes": [i for part in parts for i in part.info.get("skipped_episodes", [])],
            "datasets": [part.dataset_id for part in parts],
            "episodes_per_dataset": [len(part) for part in parts],
            # one env's data, as its sizes say; the id only when every part records the same one
            "env_id": first.info.get("env_id") if len({part.info.get("env_id") for part in parts}) == 1 else None,
        },
    )


def load_episodes(
    dataset: Any,
    obs_key: str = "observation",
    min_length: int = 1,
    obs_dim: int | None = None,
    action_dim: int | None = None,
) -> Episodes:
    """Load every episode of a Minari dataset into memory and validate it.

    :param dataset: a Minari id (under ``MINARI_DATASETS_PATH``), a dataset directory
        (``<dir>`` or ``<dir>/data``), an open ``minari.MinariDataset``, or a list of these
        (their episodes concatenated in order; observation and action sizes must agree); or
        :class:`Episodes` loaded before (only their sizes are checked again).
    :param obs_key: the entry of dict observations to use; flat Box observations are used as is.
    :param min_length: episodes with fewer actions are skipped with a warning (use L).
    :param obs_dim: if given, the observation size the config expects.
    :param action_dim: if given, the action size the config expects.
    """
    if isinstance(dataset, Episodes):
        return _check_dims(dataset, obs_dim, action_dim)
    if is_several(dataset):
        if not dataset:
            raise HeliosError("an empty list of datasets; pass at least one Minari id or dataset directory")
        parts = [load_episodes(d, obs_key, min_length, obs_dim, action_dim) for d in dataset]
        return parts[0] if len(parts) == 1 else _concatenate(parts)
    from sb3_helios.common.validate import dataset_read_errors

    with dataset_read_errors(dataset):  # a truncated or damaged HDF5 file: one line naming it, not a traceback
        ds = _resolve_minari_dataset(dataset)
        dataset_id = str(getattr(ds.spec, "dataset_id", None) or dataset)
        verify_checksums(ds.storage.data_path, dataset_id)
        observations, actions, ids, skipped = _read_episodes(ds, dataset_id, obs_key, min_length)
    if skipped:
        warnings.warn(
            f"skipped {len(skipped)} episode(s) of {dataset_id!r} shorter than {min_length} steps: {skipped[:10]}"
            + (" ..." if len(skipped) > 10 else ""),
            stacklevel=2,
        )
    if not actions:
        raise HeliosError(
            f"no episode of {dataset_id!r} has the {min_length} steps a skill window needs"
            f" ({len(skipped)} too short); use longer episodes or a smaller horizon"
        )
    episodes = _check_dims(
        Episodes(observations, actions, ids, dataset_id, {"skipped_episodes": skipped, "env_id": _env_id(ds)}),
        obs_dim,
        action_dim,
    )
    if any(o.shape[1] != episodes.obs_dim for o in observations) or any(a.shape[1] != episodes.action_dim for a in actions):
        raise HeliosError(f"episodes of {dataset_id!r} have differing observation or action sizes")
    return episodes


def _env_id(ds: Any) -> str | None:
    """The env id an open Minari dataset records (its ``env_spec``; None without one)."""
    spec = getattr(getattr(ds, "spec", None), "env_spec", None)
    return None if spec is None else str(spec.id)


def _read_episodes(
    ds: Any, dataset_id: str, obs_key: str, min_length: int
) -> tuple[list[np.ndarray], list[np.ndarray], list[int], list[int]]:
    """(observations, actions, ids, skipped ids) of an open dataset's episodes, each checked as it is read."""
    observations, actions, ids, skipped = [], [], [], []
    for episode in ds.iterate_episodes():
        eid = int(episode.id)
        obs = _flat_array(episode.observations, obs_key, "observations", eid)
        act = _flat_array(episode.actions, None, "actions", eid)
        if len(obs) != len(act) + 1:
            raise HeliosError(
                f"episode {eid} of {dataset_id!r} has {len(obs)} observations for {len(act)} actions (expected one more)"
            )
        _check_sizes(obs, act, ds, obs_key, dataset_id, eid)
        check_episode(obs, act, getattr(ds, "action_space", None), dataset_id, eid)
        if len(act) < min_length:
            skipped.append(eid)
            continue
        observations.append(obs)
        actions.append(act)
        ids.append(eid)
    return observations, actions, ids, skipped


def _check_dims(episodes: Episodes, obs_dim: int | None, action_dim: int | None) -> Episodes:
    """``episodes`` if their sizes are those the caller expects; a one-line error naming the config key if not."""
    if obs_dim is not None and episodes.obs_dim != int(obs_dim):
        raise HeliosError(
            f"dataset {episodes.dataset_id!r} has {episodes.obs_dim}-D observations but the config expects data.obs_dim={obs_dim}; "
            "pass a config made for this data (data.obs_dim: null takes the dataset's size, net.obs_features: null all its entries)"
        )
    if action_dim is not None and episodes.action_dim != int(action_dim):
        raise HeliosError(
            f"dataset {episodes.dataset_id!r} has {episodes.action_dim}-D actions but the config expects data.action_dim={action_dim}; "
            "pass a config made for this data (data.action_dim: null takes the dataset's size)"
        )
    return episodes


def split_episodes(episodes: Episodes, val_fraction: float = 0.01, seed: int = 0) -> tuple[Episodes, Episodes]:
    """Split by episode into (train, validation); at least one validation episode when >= 2.

    The split is a seeded permutation, independent of the training seed.
    """
    n = len(episodes)
    if not 0.0 <= val_fraction < 1.0:
        raise HeliosError(f"data.val_fraction must be in [0, 1), not {val_fraction}")
    n_val = 0
    if n >= 2 and val_fraction > 0:
        n_val = min(n - 1, max(1, int(round(val_fraction * n))))
    order = np.random.default_rng(seed).permutation(n)
    return episodes.subset(np.sort(order[n_val:])), episodes.subset(np.sort(order[:n_val]))


class SkillWindows(torch.utils.data.Dataset):
    """All windows (``s_0..s_L``, ``a_0..a_{L-1}``) of some episodes, held as flat tensors.

    Item ``i`` enumerates every valid window once (episode by episode, start by start);
    :meth:`sample` draws a batch the reference way: an episode uniformly, then a start uniformly.
    """

    def __init__(self, episodes: Episodes, horizon: int) -> None:
        if horizon < 1:
            raise HeliosError(f"the skill horizon must be >= 1, not {horizon}")
        self.horizon = int(horizon)
        self.dataset_id = episodes.dataset_id
        lengths = np.array([len(a) for a in episodes.actions], dtype=np.int64)
        keep = lengths >= self.horizon
        if not keep.any():
            raise HeliosError(f"no episode has the {self.horizon} steps a skill window needs")
        kept = [i for i in range(len(episodes)) if keep[i]]
        self.episode_ids = [episodes.episode_ids[i] for i in kept]
        lengths = lengths[keep]
        self.n_starts = torch.as_tensor(lengths - self.horizon + 1)
        # Offsets of each episode in the flat arrays: T_e + 1 states and T_e actions each.
        self.obs_offsets = torch.as_tensor(np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]))
        self.act_offsets = torch.as_tensor(np.concatenate([[0], np.cumsum(lengths)[:-1]]))
        self.window_offsets = torch.as_tensor(np.concatenate([[0], np.cumsum(self.n_starts.numpy())]))
        self.observations = torch.from_numpy(np.concatenate([episodes.observations[i] for i in kept]))
        self.actions = torch.from_numpy(np.concatenate([episodes.actions[i] for i in kept]))
        self._state_steps = torch.arange(self.horizon + 1)
        self._action_steps = torch.arange(self.horizon)

    @property
    def n_episodes(self) -> int:
        return len(self.n_starts)

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def __len__(self) -> int:
        return int(self.window_offsets[-1])

    def locate(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(episode position, start step) of flat window indices."""
        index = torch.as_tensor(index, dtype=torch.long)
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= len(self)):
            raise IndexError(f"window index out of range [0, {len(self)})")
        episode = torch.searchsorted(self.window_offsets, index, right=True) - 1
        return episode, index - self.window_offsets[episode]

    def gather(self, episode: torch.Tensor, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """States (B, L+1, S) and actions (B, L, A) of the windows at (episode, start)."""
        obs_idx = (self.obs_offsets[episode] + start)[:, None] + self._state_steps
        act_idx = (self.act_offsets[episode] + start)[:, None] + self._action_steps
        return self.observations[obs_idx], self.actions[act_idx]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        episode, start = self.locate(torch.tensor([index]))
        states, actions = self.gather(episode, start)
        return states[0], actions[0]

    def windows(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched :meth:`__getitem__` for a tensor of flat window indices."""
        return self.gather(*self.locate(index))

    def sample_locations(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(episode, start) of ``batch_size`` windows: episode uniformly, then start uniformly."""
        episode = torch.randint(self.n_episodes, (batch_size,), generator=generator)
        start = (torch.rand(batch_size, generator=generator, dtype=torch.float64) * self.n_starts[episode]).long()
        return episode, start

    def sample(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """A batch of windows drawn like the reference; see :meth:`sample_locations`."""
        return self.gather(*self.sample_locations(batch_size, generator))
