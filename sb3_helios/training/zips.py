"""Model zips and replay buffers: atomic saves, content checks, and loading a zip as its method.

The method a zip was trained as is saved in it (:data:`sb3_helios.methods.METHOD_ATTR`); a zip
from before that is recognised by its stored policy class (:func:`detect_algo_family`).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_path, is_zip_file, zip_crc_problem
from sb3_helios.helios_sac.buffers import save_replay_buffer_at_fill
from sb3_helios.methods import LOAD_FAMILIES, METHOD_ATTR, METHODS, SKILL_LOAD_FAMILY, get_method, method_of_data


def zip_data(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON ``data`` record of an SB3 zip (class names, num_timesteps) without loading it."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        raise HeliosError(f"{str(path)!r} is not a Stable-Baselines3 model zip") from None


def zip_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` is not a complete SB3 zip (a member fails its CRC check, no ``data`` record, ...); None if it is.

    A content check (:func:`~sb3_helios.common.io.zip_crc_problem`, shared with the ``torch.save``
    artifacts): a zip with a few bytes overwritten is caught as well as a truncated one.
    """
    problem = zip_crc_problem(path)
    if problem is not None:
        return problem
    try:
        with zipfile.ZipFile(path) as archive:
            json.loads(archive.read("data"))
    except (OSError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError, ValueError,
            RuntimeError, NotImplementedError) as exc:  # fmt: skip
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'}"
    return None


def check_zip(
    path: str | os.PathLike, fix: str = "pass an intact zip (a truncated or overwritten one cannot be loaded)"
) -> None:
    """Refuse a damaged SB3 zip with a one-line error (:func:`zip_problem`)."""
    problem = zip_problem(path)
    if problem is not None:
        is_zip = is_zip_file(path)
        if is_zip:
            try:
                with zipfile.ZipFile(path) as archive:
                    is_zip = "data" in archive.namelist()  # a torch.save file is a zip too, without SB3's record
            except (OSError, zipfile.BadZipFile, ValueError):
                pass  # unreadable index: a damaged zip
        if not is_zip:  # not a damaged SB3 zip: no SB3 zip at all
            raise HeliosError(f"{str(path)!r} is not a Stable-Baselines3 model zip")
        raise HeliosError(f"model zip {str(path)!r} is damaged ({problem}); {fix}")


def zip_space_shapes(path: str | os.PathLike) -> tuple[tuple[int, ...] | None, tuple[int, ...] | None]:
    """The observation and action shapes an SB3 zip was trained with, read from its ``data`` record (None: not recorded)."""
    data = zip_data(path)
    return _space_shape(data.get("observation_space")), _space_shape(data.get("action_space"))


def _space_shape(space: Any) -> tuple[int, ...] | None:
    """The ``_shape`` SB3 writes beside a serialised space (a Box's), as a tuple."""
    shape = space.get("_shape") if isinstance(space, dict) else None
    return tuple(int(n) for n in shape) if isinstance(shape, list) else None


def check_zip_spaces(path: str | os.PathLike, obs_shape: tuple[int, ...], action_shape: tuple[int, ...], env_id: str) -> None:
    """Refuse a zip of another env (its observation or action shape is not ``env_id``'s), naming both shapes.

    A HeliosSAC zip acts in its skill model's latent space, not on the env's actions: only its observations are compared.
    """
    zip_obs, zip_act = zip_space_shapes(path)
    skill = detect_algo_family(path) == SKILL_LOAD_FAMILY
    obs_shape, action_shape = tuple(obs_shape), tuple(action_shape)
    if (zip_obs is None or zip_obs == obs_shape) and (skill or zip_act is None or zip_act == action_shape):
        return
    theirs = f"observations of shape {zip_obs}" + ("" if skill else f" and actions of shape {zip_act}")
    ours = f"{obs_shape}" + ("" if skill else f" and {action_shape}")
    raise HeliosError(f"model zip {str(path)!r} was trained on {theirs}, but {env_id} has {ours} (a zip of another env); "
                      f"pass a zip trained on {env_id} by `helios-sb3 train`")  # fmt: skip


def atomic_save_model(model: BaseAlgorithm, path: str | os.PathLike) -> None:
    """``model.save`` through a temporary file: a crash never leaves a truncated zip."""
    with atomic_path(path) as tmp:
        model.save(tmp)


def atomic_save_replay_buffer(model: BaseAlgorithm, path: str | os.PathLike) -> None:
    """The model's replay buffer pickled at its fill (``load_replay_buffer`` restores its capacity), through a temporary file."""
    with atomic_path(path) as tmp:
        save_replay_buffer_at_fill(model.replay_buffer, tmp)  # type: ignore[attr-defined]


def load_replay_buffer_checked(model: BaseAlgorithm, path: Path) -> None:
    """``model.load_replay_buffer`` with a one-line error for a damaged (truncated, foreign) pickle."""
    import pickle

    try:
        model.load_replay_buffer(path)  # type: ignore[attr-defined]
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError,
            KeyError, OSError, AssertionError) as exc:  # fmt: skip
        raise HeliosError(
            f"replay buffer {str(path)!r} is damaged ({type(exc).__name__}); delete it to resume without it "
            "(the run then refills its buffer first)"
        ) from None


def load_algorithm(algo: str, path: str | os.PathLike, device: str = "auto", **kwargs: Any) -> BaseAlgorithm:
    """Load a zip of ``algo``'s class; a zip of another load family is refused with a one-line error.

    ``bc`` and ``sac`` share a family: a BCSAC zip is an SB3 SAC zip and loads as either.
    """
    spec = get_method(algo)
    path = Path(path)
    if not path.is_file():
        raise HeliosError(f"model {str(path)!r} does not exist")
    check_zip(path)
    kind = detect_algo_family(path)
    if kind != spec.load_family:
        choices = "/".join(name for name, other in METHODS.items() if other.load_family == kind)
        what = LOAD_FAMILIES.get(kind, f"a {kind}")
        raise HeliosError(f"{str(path)!r} is {what} model; it cannot be used as --algo {algo} (use --algo {choices})")
    model = spec.algo_class().load(path, device=device, **kwargs)
    setattr(model, METHOD_ATTR, algo)  # the method it is used as (an older zip had none): saved with it from now on
    return model


def method_of_zip(path: str | os.PathLike) -> str | None:
    """The method a zip was trained as, as saved in it (:data:`~sb3_helios.methods.METHOD_ATTR`); None for older zips."""
    return method_of_data(zip_data(path))


def detect_algo_family(path: str | os.PathLike) -> str:
    """The load family of a zip (see :data:`ALGO_FAMILY`): its saved method's, else guessed from its policy class.

    The guess (zips saved before the method name was): ``'flat_prior'`` for FlatPriorSAC (raw env,
    no skill wrapper, no DPM), ``'helios'`` for a HeliosSAC, ``'sac'`` for an SB3 SAC zip (flat
    SAC and BCSAC, whose policy is SAC's own).
    """
    data = zip_data(path)
    method = method_of_data(data)
    if method is not None:
        return METHODS[method].load_family
    policy = data.get("policy_class", {})
    text = json.dumps(policy) if isinstance(policy, dict) else str(policy)
    # FlatPriorSAC's policy lives in sb3_helios too: test it before the skill-space family.
    if "baselines.flat_prior" in text or "FlatPriorSACPolicy" in text:
        return "flat_prior"
    if "sb3_helios" in text or "helios_sac" in text:
        return "helios"
    if "stable_baselines3.sac" in text:
        return "sac"
    module = policy.get("__module__", "?") if isinstance(policy, dict) else policy
    raise HeliosError(f"{str(path)!r} is neither a HeliosSAC, FlatPriorSAC nor a SAC model (policy {module})")
