"""Hyperparameters of a Phase II run: ``zoo_configs/<algo>.yml`` keyed by env id, ``-params`` overrides, and their resolution.

Values keep their config spelling until :func:`resolve_hyperparams` turns them into constructor
arguments (``policy_kwargs`` strings evaluated, ``lin_<x>`` learning rates made SB3 schedules,
env-step keys divided by the skill horizon L).
"""

from __future__ import annotations

import ast
import inspect
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.utils import LinearSchedule

from sb3_helios.common.errors import HeliosError
from sb3_helios.domains import DOMAINS, default_domain, get_domain, registered_env_ids
from sb3_helios.methods import METHODS, get_method, method_names

#: Phase II methods, from the registry (:mod:`sb3_helios.methods`) at import: three in skill space
#: (HeliosSAC), three flat baselines on raw actions. Code that must see methods registered later
#: reads the registry itself.
ALGOS: tuple[str, ...] = method_names()
SKILL_ALGOS: tuple[str, ...] = method_names("skill")
FLAT_ALGOS: tuple[str, ...] = method_names("flat")
#: The kind of zip each method writes (:attr:`MethodSpec.load_family`), as :func:`detect_algo_family` reads it back.
ALGO_FAMILY: dict[str, str] = {name: spec.load_family for name, spec in METHODS.items()}
#: Env ids of the registered domains at import (:mod:`sb3_helios.domains`); any other Gymnasium id
#: runs through the generic domain. Code that must see domains registered later reads the registry.
ENV_IDS: tuple[str, ...] = registered_env_ids()
#: Config keys that count environment steps (divided by the skill horizon L).
ENV_STEP_KEYS: tuple[str, ...] = ("n_timesteps", "learning_starts")
#: RL Zoo keys that are not algorithm arguments.
ZOO_KEYS: tuple[str, ...] = ("n_timesteps", "policy", "n_envs")
#: Keys of the skill wrapper (skill algos only).
WRAPPER_KEYS: tuple[str, ...] = ("latent_bound", "latent_map")
#: Constructor arguments the experiment manager sets itself, or that need Python objects (the ones a
#: method fixes, its :attr:`~sb3_helios.methods.MethodSpec.model_kwargs`, are left out of its keys too).
_NOT_CONFIG = {
    "self", "policy", "env", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model",
    "skill_model", "action_noise", "replay_buffer_class", "args", "kwargs", "prior",
}  # fmt: skip


def fixed_keys() -> set[str]:
    """The constructor arguments some method fixes (:attr:`MethodSpec.model_kwargs`): not config keys of that method."""
    return {key for spec in METHODS.values() for key in spec.model_kwargs}


def _fixed_hint(keys: Sequence[str]) -> str:
    """What each method fixes ``keys`` to, e.g. `` (regularization is fixed by --algo: helios/spirl = prior, ssp = entropy)``."""
    parts = []
    for key in keys:
        by_value: dict[str, list[str]] = {}
        for name, spec in METHODS.items():
            if key in spec.model_kwargs:
                by_value.setdefault(str(spec.model_kwargs[key]), []).append(name)
        parts.append(f"{key} is fixed by --algo: " + ", ".join(f"{'/'.join(n)} = {v}" for v, n in by_value.items()))
    return f" ({'; '.join(parts)})" if parts else ""


def parse_value(text: str) -> Any:
    """A ``key:value`` value: a Python literal (``1e-3``, ``True``, ``[64, 64]``) or a plain string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_key_values(items: Sequence[str] | None, what: str = "-params") -> dict[str, Any]:
    """Parse RL Zoo's ``key:value`` pairs (the value may itself contain ``:``)."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = str(item).partition(":")
        if not sep or not key:
            raise HeliosError(f"{what} expects key:value pairs (e.g. learning_rate:3e-4); got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def int_like(value: Any, name: str) -> int:
    """An integer from ``1500000``, ``1.5e6`` or ``'1.5e6'``; refuses fractions by name."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise HeliosError(f"{name} must be a whole number; got {value!r}") from None
    if not np.isfinite(number) or number != int(number):
        raise HeliosError(f"{name} must be a whole number; got {value!r}")
    return int(number)


def config_dir() -> Path:
    """The folder holding ``<algo>.yml`` (shipped with the package)."""
    return Path(__file__).resolve().parents[1] / "zoo_configs"


def algo_class(algo: str) -> type[BaseAlgorithm]:
    """The algorithm class of a registered method (HeliosSAC, FlatPriorSAC, BCSAC, SB3's SAC, ...)."""
    return get_method(algo).algo_class()


def check_algo(algo: str) -> None:
    """Refuse a method that is not registered."""
    get_method(algo)


def check_env_id(env_id: str) -> None:
    """Refuse an env id that is neither a domain's nor registered with Gymnasium."""
    get_domain(env_id)


def valid_hyperparam_keys(algo: str) -> list[str]:
    """Every key a ``zoo_configs/<algo>.yml`` entry (or ``-params``) may set."""
    spec = get_method(algo)
    names: set[str] = set()
    # A class that forwards **kwargs (HeliosSAC to SAC) also takes its parent's arguments.
    for klass in spec.algo_class().__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(klass.__init__).parameters
        names.update(params)
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            break
    names = (names - _NOT_CONFIG - set(spec.model_kwargs)) | set(ZOO_KEYS) | set(spec.extra_keys)
    if spec.is_skill:
        names.update(WRAPPER_KEYS)
    return sorted(names)


def check_hyperparam_keys(algo: str, hyperparams: Mapping[str, Any], source: str) -> None:
    valid = valid_hyperparam_keys(algo)
    unknown = sorted(set(hyperparams) - set(valid))
    if unknown:
        hint = _fixed_hint([k for k in unknown if k in fixed_keys()])
        raise HeliosError(
            f"unknown hyperparameter(s) {unknown} in {source} for --algo {algo}{hint}; valid keys: {', '.join(valid)}"
        )


def read_yaml(path: str | os.PathLike, what: str) -> Any:
    path = Path(path)
    if not path.is_file():
        raise HeliosError(f"{what} {str(path)!r} does not exist")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise HeliosError(f"{what} {str(path)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None


def load_hyperparams(
    algo: str,
    env_id: str,
    config_file: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` in ``config_file`` (default ``zoo_configs/<algo>.yml``) with ``overrides``.

    Values keep their config spelling (``policy_kwargs`` as a string, ``n_timesteps`` in env
    steps): this is what ``config.yml`` records.
    """
    check_algo(algo)
    check_env_id(env_id)
    path = Path(config_file) if config_file is not None else config_dir() / f"{algo}.yml"
    configs = read_yaml(path, "hyperparameter file")
    fallback = default_domain().env_id
    generic = all(spec.env_id != env_id for spec in DOMAINS.values())
    if config_file is None and generic and isinstance(configs, dict) and env_id not in configs and fallback in configs:
        # An env no domain registers: the packaged file has no entry for it; the default domain's is a sane start.
        print(f"note: {path.name} has no {env_id} entry; using its {fallback} hyperparameters "
              f"(pass -conf FILE with a {env_id} entry to set your own)", file=sys.stderr)  # fmt: skip
        env_id = fallback
    if not isinstance(configs, dict) or env_id not in configs:
        known = sorted(configs) if isinstance(configs, dict) else []
        raise HeliosError(f"{str(path)!r} has no entry for env {env_id!r} (entries: {known}); add one keyed by the env id")
    hyperparams = dict(configs[env_id] or {})
    check_hyperparam_keys(algo, hyperparams, repr(str(path)))
    if overrides:
        check_hyperparam_keys(algo, overrides, "-params")
        hyperparams.update(overrides)
    return hyperparams


_EVAL_NAMESPACE = {"dict": dict, "list": list, "tuple": tuple, "nn": torch.nn, "th": torch, "torch": torch}


def _resolve_class(value: Any, key: str) -> Any:
    """``'LeakyReLU'`` / ``'nn.LeakyReLU'`` / ``'th.optim.Adam'`` -> the class (YAML cannot hold classes)."""
    if not isinstance(value, str):
        return value
    name = value.split(".")[-1]
    for module in (torch.nn, torch.optim):
        if isinstance(getattr(module, name, None), type):
            return getattr(module, name)
    raise HeliosError(f"policy_kwargs.{key} = {value!r} is not a torch.nn or torch.optim class")


def resolve_policy_kwargs(value: Any) -> dict[str, Any]:
    """``policy_kwargs`` as a dict: RL Zoo's Python string (``"dict(net_arch=[256, 256])"``) or a mapping."""
    if value is None:
        return {}
    if isinstance(value, str):
        try:
            value = eval(value, {"__builtins__": {}}, dict(_EVAL_NAMESPACE))  # noqa: S307 - restricted namespace
        except Exception as exc:  # any error in the user's expression is bad input
            raise HeliosError(f"policy_kwargs {value!r} is not a valid expression: {exc}") from None
    if not isinstance(value, dict):
        raise HeliosError(f"policy_kwargs must be a dict or a dict(...) string; got {value!r}")
    value = dict(value)
    for key in ("activation_fn", "optimizer_class"):
        if key in value:
            value[key] = _resolve_class(value[key], key)
    return value


@dataclass
class ResolvedHyperparams:
    """The config split into what each consumer needs, in the agent's own units (skill steps)."""

    policy: str
    n_envs: int
    total_timesteps: int  # agent steps (skills): n_timesteps // L
    wrapper_kwargs: dict[str, Any]
    algo_kwargs: dict[str, Any]


def resolve_hyperparams(hyperparams: Mapping[str, Any], horizon: int) -> ResolvedHyperparams:
    """Turn a config entry into constructor arguments; env-step keys are divided by ``horizon``."""
    hp = dict(hyperparams)
    budget = hp.get("n_timesteps")
    if budget is None:
        raise HeliosError("no budget: pass -n ENV_STEPS or set n_timesteps in the config")
    budget = int_like(budget, "n_timesteps (-n)")
    unit = f"skill (L = {horizon} env steps)" if horizon > 1 else "env step"
    if budget < horizon or budget < 1:
        raise HeliosError(f"-n {budget} env steps is smaller than one {unit}; pass -n >= {max(horizon, 1)}")
    n_envs = int_like(hp.pop("n_envs", 1), "n_envs")
    if n_envs < 1:
        raise HeliosError(f"n_envs must be >= 1; got {n_envs}")
    hp.pop("n_timesteps", None)
    policy = str(hp.pop("policy", "MlpPolicy"))
    wrapper_kwargs = {k: hp.pop(k) for k in WRAPPER_KEYS if k in hp}
    if "learning_starts" in hp:
        hp["learning_starts"] = int_like(hp["learning_starts"], "learning_starts") // horizon
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = resolve_policy_kwargs(hp["policy_kwargs"])
    lr = hp.get("learning_rate")
    if isinstance(lr, str):
        if not lr.startswith("lin_"):
            raise HeliosError(f"learning_rate {lr!r}: use a number or 'lin_<initial>' for a linear schedule")
        hp["learning_rate"] = LinearSchedule(float(lr[4:]), 0.0, 1.0)  # progress_remaining * initial, as RL Zoo's
    if isinstance(hp.get("train_freq"), list):
        hp["train_freq"] = tuple(hp["train_freq"])
    return ResolvedHyperparams(policy, n_envs, budget // horizon, wrapper_kwargs, hp)


def env_steps_to_calls(env_steps: int, horizon: int, n_envs: int) -> int:
    """Callback calls for a period of ``env_steps``: one call = ``n_envs`` skills of L env steps; <= 0 disables."""
    if env_steps <= 0:
        return -1
    return max(int(env_steps) // (horizon * n_envs), 1)
