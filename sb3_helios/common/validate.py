"""The one validation path of every command's input, run before any work or folder creation.

Each check raises :class:`~sb3_helios.common.errors.HeliosError` with a one-line message that
names the problem and the fix; the CLI prints it as ``error: ...`` (exit code 2).
"""

from __future__ import annotations

import contextlib
import errno
import numbers
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_helios.common.errors import HeliosError

#: Devices a command takes: ``auto``, ``cpu``, ``cuda``, ``cuda:N``, ``mps``.
_DEVICE_RE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")


def check_seed(seed: Any, name: str = "--seed") -> int | None:
    """A seed: None (drawn or the run's own) or an integer >= 0 (below 2**32, numpy's limit)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise HeliosError(f"{name} must be a whole number >= 0; got {seed!r}")
    if not 0 <= int(seed) < 2**32:
        raise HeliosError(f"{name} must be between 0 and 2**32 - 1; got {seed}")
    return int(seed)


def check_device(device: Any, name: str = "--device", allow_auto: bool = True) -> str:
    """A torch device this machine has: ``auto``, ``cpu``, ``cuda``, ``cuda:N`` or ``mps``."""
    import torch

    text = str(device).strip().lower()
    if not _DEVICE_RE.match(text) or (text == "auto" and not allow_auto):
        choices = "auto, cpu, cuda, cuda:N or mps" if allow_auto else "cpu, cuda, cuda:N or mps"
        raise HeliosError(f"unknown {name} {device!r}; use {choices}")
    if text.startswith("cuda"):
        if not torch.cuda.is_available():
            raise HeliosError(f"{name} {device} requested but no CUDA GPU is available; use {name} cpu")
        index = int(text.split(":")[1]) if ":" in text else 0
        if index >= torch.cuda.device_count():
            raise HeliosError(f"{name} {device}: this machine has {torch.cuda.device_count()} CUDA GPU(s); use cuda:0")
    if text == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise HeliosError(f"{name} mps requested but MPS is not available; use {name} cpu")
    return text


# --------------------------------------------------------------------------- env kwargs
def check_env_kwargs(
    env_kwargs: Mapping[str, Any] | None, name: str = "--env-kwargs", env_id: str | None = None
) -> dict[str, Any]:
    """``env_kwargs`` checked by the rule of ``env_id``'s domain (:mod:`sb3_helios.domains`; default: the kitchen)."""
    from sb3_helios.domains import default_domain, get_domain

    domain = default_domain() if env_id is None else get_domain(env_id)
    return domain.check_env_kwargs(env_kwargs, name)


# --------------------------------------------------------------------------- hyperparameters
def is_number(value: Any) -> bool:
    """A finite real number (not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and value == value and abs(value) != float("inf")


def is_whole(value: Any) -> bool:
    """A finite whole number (``3`` or ``3.0``; not a bool)."""
    return is_number(value) and float(value) == int(value)


def _bad(key: str, value: Any, want: str) -> HeliosError:
    return HeliosError(f"hyperparameter {key} must be {want}; got {value!r} (fix it in -params or the config file)")


def _positive_int(key: str, value: Any, low: int = 1, also: tuple[int, ...] = ()) -> None:
    if not (is_whole(value) and (value >= low or value in also)):
        extra = "".join(f" or {a}" for a in also)
        raise _bad(key, value, f"a whole number >= {low}{extra}")


def check_hyperparam_values(hyperparams: Mapping[str, Any]) -> None:
    """Type and range of the Phase II hyperparameters (in config units, before any resolution).

    Unknown keys are :func:`sb3_helios.train.check_hyperparam_keys`'s job; keys not listed here
    (network shapes, policy kwargs, ...) are checked where they are built.
    """
    hp = dict(hyperparams)
    if "learning_rate" in hp:
        lr = hp["learning_rate"]
        if isinstance(lr, str) and lr.startswith("lin_"):
            try:
                lr = float(lr[4:])
            except ValueError:
                raise _bad("learning_rate", hp["learning_rate"], "a number > 0 or 'lin_<initial>'") from None
        if not (is_number(lr) and lr > 0):
            raise _bad("learning_rate", hp["learning_rate"], "a number > 0 or 'lin_<initial>'")
    for key in ("batch_size", "buffer_size", "n_envs", "target_update_interval", "bc_batch_size"):
        if key in hp:
            _positive_int(key, hp[key])
    for key, low in (("learning_starts", 0), ("bc_epochs", 1)):  # (no epoch of BC would leave SAC alone)
        if key in hp:
            if isinstance(hp[key], str):  # '1e4' from a YAML file
                try:
                    hp[key] = float(hp[key])
                except ValueError:
                    pass
            _positive_int(key, hp[key], low=low)
    if "n_timesteps" in hp:
        value = hp["n_timesteps"]
        try:
            ok = float(value) >= 1 and float(value) == int(float(value))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise _bad("n_timesteps", value, "a whole number of env steps >= 1")
    if "gradient_steps" in hp:
        _positive_int("gradient_steps", hp["gradient_steps"], also=(-1,))
    if "gamma" in hp and not (is_number(hp["gamma"]) and 0 < hp["gamma"] <= 1):
        raise _bad("gamma", hp["gamma"], "a number in (0, 1]")
    if "tau" in hp and not (is_number(hp["tau"]) and 0 < hp["tau"] <= 1):
        raise _bad("tau", hp["tau"], "a number in (0, 1]")
    if "train_freq" in hp:
        freq = hp["train_freq"]
        if isinstance(freq, (list, tuple)):
            if len(freq) != 2 or freq[1] not in ("step", "episode"):
                raise _bad("train_freq", freq, "a whole number >= 1 or [N, 'step' | 'episode']")
            freq = freq[0]
        if not (is_whole(freq) and freq >= 1):
            raise _bad("train_freq", hp["train_freq"], "a whole number >= 1 or [N, 'step' | 'episode']")
    if "ent_coef" in hp:
        value = hp["ent_coef"]
        ok = is_number(value) and value >= 0
        if isinstance(value, str) and (value == "auto" or value.startswith("auto_")):
            try:
                ok = value == "auto" or float(value[5:]) > 0
            except ValueError:
                ok = False
        if not ok:
            raise _bad("ent_coef", value, "a number >= 0, 'auto' or 'auto_<initial>'")
    for key in ("target_divergence", "bc_learning_rate", "latent_bound", "temperature_lr"):
        if key in hp and hp[key] is not None and not (is_number(hp[key]) and hp[key] > 0):
            raise _bad(key, hp[key], "a number > 0")


def check_frequency(value: Any, name: str) -> int:
    """An evaluation / checkpoint period in env steps: >= 1, or 0 / -1 to turn it off."""
    if not (is_whole(value) and value >= -1):
        raise HeliosError(f"{name} must be a whole number of env steps >= 1 (0 turns it off); got {value!r}")
    return int(value)


def check_num_threads(value: Any, name: str = "--num-threads", torch_default: Any = -1) -> Any:
    """Torch CPU threads: a whole number >= 1, or ``torch_default`` (torch's own count); 0 or -5 never mean a count."""
    if value == torch_default and not isinstance(value, bool):
        return value
    if not (is_whole(value) and value >= 1):
        keep = f"{torch_default} keeps torch's default" if torch_default is not None else "leave it out for torch's default"
        raise HeliosError(f"{name} must be a whole number of threads >= 1 ({keep}); got {value!r}")
    return int(value)


#: Stable-Baselines3's verbosity levels: 0 quiet, 1 info, 2 debug.
VERBOSE_LEVELS = (0, 1, 2)


def check_verbose(value: Any, name: str = "--verbose") -> int:
    """A verbosity level SB3 knows (0, 1 or 2): another value would pass silently as one of them."""
    if not (is_whole(value) and value in VERBOSE_LEVELS):
        raise HeliosError(f"{name} must be 0 (quiet), 1 (info) or 2 (debug); got {value!r}")
    return int(value)


# --------------------------------------------------------------------------- output paths
def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (the root if none does)."""
    while not path.exists() and path.parent != path:
        path = path.parent
    return path


def check_output_dir(path: str | os.PathLike, name: str = "--out") -> Path:
    """A directory this process can create or write into; nothing is created.

    Refused: a path that is a file (or has a file as an ancestor) and a directory (or the
    nearest existing ancestor) this process cannot write. The write test makes and removes a
    probe file, so it also sees read-only file systems and ACLs.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise HeliosError(f"{name} {str(path)!r} is a file, not a directory; pass a directory path")
    probe_dir = _nearest_existing(path)
    if probe_dir.exists() and not probe_dir.is_dir():
        raise HeliosError(f"{name} {str(path)!r} lies under {str(probe_dir)!r}, which is a file; pass a directory path")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write_probe.", dir=probe_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = "read-only" if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS) else "not writable"
        raise HeliosError(f"{name} {str(path)!r} cannot be written ({str(probe_dir)!r} is {reason}: "
                          f"{exc.strerror or exc}); pass a writable directory") from None  # fmt: skip
    return path


def check_free_space(path: str | os.PathLike, needed_bytes: int, what: str, name: str = "--out") -> None:
    """Refuse, before any work, an output place whose file system has less room than ``needed_bytes``.

    A full disk found mid-run costs the work done so far and, for torch files, surfaces as an
    opaque ``RuntimeError`` of its zip writer; ``what`` says what needs the room.
    """
    free = shutil.disk_usage(_nearest_existing(Path(path))).free
    if free < needed_bytes:
        raise HeliosError(f"{name} {str(path)!r} has {free / 1e6:.1f} MB free, and {what} needs ~{needed_bytes / 1e6:.1f} MB; "
                          "free some space or pass another place")  # fmt: skip


def check_output_file(path: str | os.PathLike, name: str) -> Path:
    """A file path whose directory can be written and that is not a directory itself."""
    path = Path(path)
    if path.is_dir():
        raise HeliosError(f"{name} {str(path)!r} is a directory; pass a file path")
    check_output_dir(path.parent if str(path.parent) else Path("."), name=f"{name}'s folder")
    return path


def dataset_name(dataset: Any) -> str:
    """A dataset (id, path, open ``MinariDataset``, or a list of them) for messages: ``'a'`` or ``'a' + 'b'``."""
    if isinstance(dataset, (list, tuple)):
        return " + ".join(dataset_name(d) for d in dataset)
    return repr(str(getattr(dataset, "spec", None) and dataset.spec.dataset_id or dataset))


def check_datasets(dataset: Any, collected: Sequence[str] = (), name: str = "--dataset") -> None:
    """Each dataset named (one, or every one of a list) is there and opens: a missing one is refused up front, not in a run.

    :param collected: Minari ids that are made when missing (the default dataset): not looked for.
    """
    from sb3_helios.data.minari_data import _resolve_minari_dataset, is_several

    members = list(dataset) if is_several(dataset) else [dataset]
    for member in members:
        if isinstance(member, (str, os.PathLike)) and os.fspath(member) in collected:
            continue
        try:
            _resolve_minari_dataset(member)
        except HeliosError as exc:
            raise HeliosError(f"{name} {dataset_name(dataset)}: {exc}" if len(members) > 1 else str(exc)) from None


@contextlib.contextmanager
def dataset_read_errors(dataset: Any) -> Iterator[None]:
    """Inside the block, a dataset file that cannot be read (truncated or damaged HDF5) is a one-line HeliosError."""
    try:
        yield
    except HeliosError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError, EOFError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else "unreadable"
        raise HeliosError(
            f"dataset {dataset_name(dataset)} cannot be read "
            f"({type(exc).__name__}: {detail}); it is truncated or damaged: recreate it with `helios-sb3 collect`"
        ) from None
