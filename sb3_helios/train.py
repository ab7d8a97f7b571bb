"""Phase II experiment manager: RL Zoo-style training runs of HELIOS, SPIRL, SSP and the flat baselines.

A small re-implementation of the part of RL Zoo's ``ExperimentManager`` this project needs:
hyperparameters from ``zoo_configs/<algo>.yml`` keyed by env id, output in
``<log_folder>/<algo>/<env>_<N>/`` (``<env>.zip``, ``best_model.zip``, ``evaluations.npz``,
``0.monitor.csv``, ``<env>/config.yml``, ``<env>/args.yml``), evaluation and checkpoint
callbacks, continuing from a zip (``-i``) and resuming an interrupted run (``--resume``).

Methods: ``helios``, ``spirl``, ``ssp`` (HeliosSAC in the latent space of a skill model),
``flat_prior`` (FlatPriorSAC on raw actions, regularised towards a single-step action prior),
``bc`` (BCSAC: SAC whose actor is first cloned from a Minari dataset) and ``sac`` (SB3 SAC).

Budgets (``n_timesteps``, ``learning_starts``, ``eval_freq``, ``save_freq``) are given in
*environment* steps, the unit of the paper's 1.5 M budget; a skill agent acts once per skill
of L env steps, so they are divided by L (and, for the callbacks, by ``n_envs``, because SB3
counts callback calls, one per vectorised step).
"""

from __future__ import annotations

import ast
import inspect
import json
import os
import re
import shutil
import sys
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_path, atomic_write_text, clean_stale_tmp, terminate_as_interrupt, yaml_safe
from sb3_helios.common.validate import (
    check_device,
    check_env_kwargs,
    check_frequency,
    check_hyperparam_values,
    check_output_dir,
    check_seed,
)
from sb3_helios.helios_sac.callbacks import SkillStatsCallback
from sb3_helios.methods import METHOD_ATTR, METHODS, get_method, method_names, method_of_data, prior_kind
from sb3_helios.envs.kitchen import (
    DEFAULT_MAX_EPISODE_STEPS,
    DEFAULT_TASKS,
    KITCHEN_ENV_ID,
    make_kitchen_env,
    validate_tasks,
)

#: Phase II methods, from the registry (:mod:`sb3_helios.methods`) at import: three in skill space
#: (HeliosSAC), three flat baselines on raw actions. Code that must see methods registered later
#: reads the registry itself.
ALGOS: tuple[str, ...] = method_names()
SKILL_ALGOS: tuple[str, ...] = method_names("skill")
FLAT_ALGOS: tuple[str, ...] = method_names("flat")
#: The kind of zip each method writes (:attr:`MethodSpec.load_family`), as :func:`detect_algo_family` reads it back.
ALGO_FAMILY: dict[str, str] = {name: spec.load_family for name, spec in METHODS.items()}
#: Env ids the factory can build.
ENV_IDS: tuple[str, ...] = (KITCHEN_ENV_ID,)
#: Config keys that count environment steps (divided by the skill horizon L).
ENV_STEP_KEYS: tuple[str, ...] = ("n_timesteps", "learning_starts")
#: RL Zoo keys that are not algorithm arguments.
ZOO_KEYS: tuple[str, ...] = ("n_timesteps", "policy", "n_envs")
#: Keys of the skill wrapper (skill algos only).
WRAPPER_KEYS: tuple[str, ...] = ("latent_bound", "latent_map")
#: Constructor arguments the experiment manager sets itself, or that need Python objects.
_NOT_CONFIG = {
    "self", "policy", "env", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model",
    "skill_model", "regularization", "action_noise", "replay_buffer_class", "args", "kwargs", "prior",
}  # fmt: skip
CHECKPOINT_PREFIX = "rl_model"
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 5
_CHECKPOINT_RE = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


# --------------------------------------------------------------------------- parsing helpers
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


# --------------------------------------------------------------------------- hyperparameters
def config_dir() -> Path:
    """The folder holding ``<algo>.yml`` (shipped with the package)."""
    return Path(__file__).resolve().parent / "zoo_configs"


def algo_class(algo: str) -> type[BaseAlgorithm]:
    """The algorithm class of a registered method (HeliosSAC, FlatPriorSAC, BCSAC, SB3's SAC, ...)."""
    return get_method(algo).algo_class()


def check_algo(algo: str) -> None:
    """Refuse a method that is not registered."""
    get_method(algo)


#: How a continued run without its replay buffer refills it (:func:`defer_training_to_refill`).
REFILLS = ("policy", "warmup")


def check_refill(refill: str) -> None:
    if refill not in REFILLS:
        raise HeliosError(f"--refill must be one of {', '.join(REFILLS)}; got {refill!r}")


def check_env_id(env_id: str) -> None:
    if env_id not in ENV_IDS:
        raise HeliosError(f"unknown env id {env_id!r}; sb3-helios trains on: {', '.join(ENV_IDS)}")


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
    names = (names - _NOT_CONFIG) | set(ZOO_KEYS) | set(spec.extra_keys)
    if spec.is_skill:
        names.update(WRAPPER_KEYS)
    return sorted(names)


def check_hyperparam_keys(algo: str, hyperparams: Mapping[str, Any], source: str) -> None:
    valid = valid_hyperparam_keys(algo)
    unknown = sorted(set(hyperparams) - set(valid))
    if unknown:
        fixed = [k for k in unknown if k == "regularization"]
        hint = " (regularization is fixed by --algo: ssp = entropy, helios/spirl = prior)" if fixed else ""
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


def _linear_schedule(initial: float) -> Callable[[float], float]:
    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    return schedule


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
        hp["learning_rate"] = _linear_schedule(float(lr[4:]))
    if isinstance(hp.get("train_freq"), list):
        hp["train_freq"] = tuple(hp["train_freq"])
    return ResolvedHyperparams(policy, n_envs, budget // horizon, wrapper_kwargs, hp)


def env_steps_to_calls(env_steps: int, horizon: int, n_envs: int) -> int:
    """Callback calls for a period of ``env_steps``: one call = ``n_envs`` skills of L env steps; <= 0 disables."""
    if env_steps <= 0:
        return -1
    return max(int(env_steps) // (horizon * n_envs), 1)


# --------------------------------------------------------------------------- run folders
def latest_run_id(log_path: str | os.PathLike, env_id: str) -> int:
    """Largest N of the ``<env_id>_<N>`` folders in ``log_path`` (0 if none), as RL Zoo does."""
    best = 0
    pattern = re.compile(rf"^{re.escape(env_id)}_(\d+)$")
    path = Path(log_path)
    if path.is_dir():
        for child in path.iterdir():
            match = pattern.match(child.name)
            if match and child.is_dir():
                best = max(best, int(match.group(1)))
    return best


def new_run_dir(log_folder: str | os.PathLike, algo: str, env_id: str) -> Path:
    """Create ``<log_folder>/<algo>/<env_id>_<N+1>`` (retrying if a parallel run took N+1)."""
    log_path = Path(log_folder) / algo
    log_path.mkdir(parents=True, exist_ok=True)
    while True:
        run = log_path / f"{env_id}_{latest_run_id(log_path, env_id) + 1}"
        try:
            run.mkdir()
            return run
        except FileExistsError:
            continue


def zip_data(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON ``data`` record of an SB3 zip (class names, num_timesteps) without loading it."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        raise HeliosError(f"{str(path)!r} is not a Stable-Baselines3 model zip") from None


@dataclass
class Snapshot:
    """A saved model to continue from, with the replay buffer saved alongside (if any)."""

    model_path: Path
    num_timesteps: int
    replay_buffer_path: Path | None


def zip_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` is not a complete SB3 zip (a member fails its CRC check, no ``data`` record, ...); None if it is.

    A content check: every member is read and checked against its CRC, so a zip with a few
    bytes overwritten is caught as well as a truncated one.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
            if bad is not None:
                return f"member {bad!r} fails its CRC check"
            json.loads(archive.read("data"))
    except (OSError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError, ValueError,
            RuntimeError, NotImplementedError) as exc:  # fmt: skip
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'}"
    return None


def check_zip(path: str | os.PathLike, fix: str = "pass an intact zip (a truncated or overwritten one cannot be loaded)") -> None:
    """Refuse a damaged SB3 zip with a one-line error (:func:`zip_problem`)."""
    problem = zip_problem(path)
    if problem is not None:
        try:
            with open(path, "rb") as handle:
                is_zip = handle.read(4) == b"PK\x03\x04"
        except OSError:
            is_zip = False
        if is_zip:
            try:
                with zipfile.ZipFile(path) as archive:
                    is_zip = "data" in archive.namelist()  # a torch.save file is a zip too, without SB3's record
            except (OSError, zipfile.BadZipFile, ValueError):
                pass  # unreadable index: a damaged zip
        if not is_zip:  # not a damaged SB3 zip: no SB3 zip at all
            raise HeliosError(f"{str(path)!r} is not a Stable-Baselines3 model zip")
        raise HeliosError(f"model zip {str(path)!r} is damaged ({problem}); {fix}")


def _grid_point_missing(run_dir: Path | None, num_timesteps: int, eval_calls: int, save_calls: int, n_envs: int) -> bool:
    """Whether the run's evaluation or checkpoint at ``num_timesteps`` (a grid point) is missing: a run
    stopped during that step's callbacks (issue 20), which :class:`SubtaskEvalCallback` and
    :class:`AtomicCheckpointCallback` then make at the start of the resumed training."""
    if run_dir is None or num_timesteps <= 0:
        return False
    calls = num_timesteps // n_envs
    if save_calls > 0 and calls % save_calls == 0 and not (run_dir / f"{CHECKPOINT_PREFIX}_{num_timesteps}_steps.zip").is_file():
        return True
    if eval_calls > 0 and calls % eval_calls == 0:
        npz = run_dir / "evaluations.npz"
        if not npz.is_file():
            return True
        with np.load(npz) as evals:
            return not len(evals["timesteps"]) or int(evals["timesteps"][-1]) < num_timesteps
    return False


def latest_snapshot(run_dir: Path, env_id: str, on_skip: Callable[[str], None] | None = None) -> Snapshot | None:
    """The intact saved model with the most agent steps in ``run_dir``: a checkpoint or ``<env>.zip``.

    A damaged snapshot (truncated, overwritten: :func:`zip_problem`) is passed over for the next
    newest, and ``on_skip`` gets a one-line note of it; if every snapshot is damaged, HeliosError.
    """
    candidates: list[Snapshot] = []
    damaged: list[str] = []
    for child in run_dir.glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        match = _CHECKPOINT_RE.match(child.name)
        if match:
            steps = int(match.group(1))
            buffer = run_dir / f"{CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl"
            candidates.append(Snapshot(child, steps, buffer if buffer.is_file() else None))
    final = run_dir / f"{env_id}.zip"
    if final.is_file():
        # Checked before its step count can be read; the loop below does not check it again.
        problem = zip_problem(final)
        if problem is None:
            steps = int(zip_data(final).get("num_timesteps", 0))
            buffer = run_dir / "replay_buffer.pkl"
            candidates.append(Snapshot(final, steps, buffer if buffer.is_file() else None))
        else:
            damaged.append(f"{final.name} ({problem})")
    chosen = None
    # Of two at the same step (a checkpoint and the save of an interrupt in that step's callbacks),
    # the one with its replay buffer: resuming from it needs no refill.
    for snapshot in sorted(candidates, key=lambda s: (s.num_timesteps, s.replay_buffer_path is not None), reverse=True):
        problem = None if snapshot.model_path == final else zip_problem(snapshot.model_path)
        if problem is None:
            chosen = snapshot
            break
        damaged.append(f"{snapshot.model_path.name} ({problem})")
    if chosen is None and damaged:
        raise HeliosError(f"every snapshot in {str(run_dir)!r} is damaged ({'; '.join(damaged)}); start a new run without --resume")
    if damaged and on_skip is not None:
        on_skip(f"warning: skipping damaged snapshot(s) {'; '.join(damaged)} in {str(run_dir)!r}; resuming from "
                f"{chosen.model_path.name} ({chosen.num_timesteps} agent steps) instead")  # fmt: skip
    return chosen


# --------------------------------------------------------------------------- environments
def tasks_completed(info: Mapping[str, Any]) -> int:
    """Subtasks completed so far in the episode, from a step's ``info``."""
    # SkillActionWrapper reports the task names, SubtaskInfo (flat envs) their number.
    value = info.get("tasks_completed", info.get("episode_task_completions", ()))
    return len(value) if isinstance(value, (list, tuple)) else int(value)


class SubtaskInfo(gym.Wrapper):
    """Add ``info['tasks_completed']`` (task names, as SkillActionWrapper reports them) and ``info['subtasks']`` (their number).

    FrankaKitchen-v1 hands out its ``episode_task_completions`` list by reference and clears it
    on reset, so an auto-resetting vec env would report none at the end of every episode; the
    copies survive. Sits inside ``Monitor``, whose CSV gets a ``subtasks`` column.
    """

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = list(info.get("episode_task_completions", ()))
        info["episode_task_completions"] = done
        info["tasks_completed"] = list(done)
        info["subtasks"] = len(done)
        return obs, reward, terminated, truncated, info


def default_env_kwargs(tasks: Sequence[str] | None = None, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Kitchen kwargs: DEFAULT_TASKS and 280 steps, then ``env_kwargs``, then ``tasks`` (``--tasks`` wins)."""
    kwargs: dict[str, Any] = {"tasks": list(DEFAULT_TASKS), "max_episode_steps": DEFAULT_MAX_EPISODE_STEPS}
    kwargs.update(env_kwargs or {})
    if tasks:
        kwargs["tasks"] = list(tasks)
    if isinstance(kwargs["tasks"], str):
        kwargs["tasks"] = [kwargs["tasks"]]
    kwargs["tasks"] = validate_tasks(kwargs["tasks"])
    kwargs["max_episode_steps"] = int_like(kwargs["max_episode_steps"], "max_episode_steps")
    return kwargs


EnvWrapper = Callable[[gym.Env], gym.Env]


def skill_wrapper(skill_model: Any, **wrapper_kwargs: Any) -> EnvWrapper:
    """A function putting an env into a SkillActionWrapper around ``skill_model`` (a CPU copy is the caller's job)."""
    from sb3_helios.envs.skill_wrapper import SkillActionWrapper

    # The decoded low-level actions are needed by neither training nor evaluation.
    kwargs = {"return_actions": False, **wrapper_kwargs}
    return lambda env: SkillActionWrapper(env, skill_model, **kwargs)


def model_wrapper(model: BaseAlgorithm) -> EnvWrapper:
    """The skill wrapper a loaded HeliosSAC was trained with (``model.wrap_env``), without decoded-action infos."""
    return lambda env: model.wrap_env(env, return_actions=False)  # type: ignore[attr-defined]


def make_monitored_env(
    env_kwargs: Mapping[str, Any],
    wrap: EnvWrapper | None = None,
    monitor_file: str | None = None,
    override_existing: bool = True,
    render_mode: str | None = None,
) -> gym.Env:
    """Kitchen -> SubtaskInfo -> Monitor (env-level episode stats) -> ``wrap`` (the skill wrapper, if any)."""
    # Gymnasium's passive checker warns that FrankaKitchen's dict observations share objects between
    # steps, on every run; the flat view copies them, so the warning is noise here.
    env = make_kitchen_env(render_mode=render_mode, **{"disable_env_checker": True, **env_kwargs})
    env = SubtaskInfo(env)
    env = Monitor(env, filename=monitor_file, info_keywords=("subtasks",), override_existing=override_existing)
    return wrap(env) if wrap is not None else env


def make_vec_env(
    env_kwargs: Mapping[str, Any],
    n_envs: int,
    seed: int,
    wrap: EnvWrapper | None = None,
    monitor_dir: Path | None = None,
    override_existing: bool = True,
    vec_env_cls: Callable[[list[Callable[[], gym.Env]]], VecEnv] = DummyVecEnv,
) -> VecEnv:
    """A seeded DummyVecEnv (or ``vec_env_cls``) of :func:`make_monitored_env` (monitor files ``<rank>.monitor.csv``).

    SB3's ``make_vec_env`` would add a second ``Monitor`` *outside* the skill wrapper, whose
    skill-level episode stats would overwrite the env-level ones.
    """

    def factory(rank: int) -> Callable[[], gym.Env]:
        def _init() -> gym.Env:
            monitor_file = None if monitor_dir is None else str(monitor_dir / str(rank))
            env = make_monitored_env(env_kwargs, wrap, monitor_file, override_existing)
            env.action_space.seed(seed + rank)
            return env

        return _init

    vec_env = vec_env_cls([factory(i) for i in range(n_envs)])
    vec_env.seed(seed)
    return vec_env


def load_prior(prior: str | os.PathLike | None, algo: str, obs_dim: int, action_dim: int) -> Any:
    """Load and check the skill model of a skill algo: it must exist and match the env's dims."""
    from sb3_helios.skills.skill_model import SkillModel

    if prior is None:
        raise HeliosError(
            f"--algo {algo} needs --prior SKILL_MODEL.pt (written by `helios-sb3 pretrain`, e.g. runs/prior/skill_model.pt)"
        )
    model = SkillModel.load(prior)
    check_skill_model_dims(model, obs_dim, action_dim, str(prior))
    return model


def load_flat_prior(prior: str | os.PathLike | None, obs_dim: int, action_dim: int) -> Any:
    """Load and check the action prior of ``--algo flat_prior``: it must exist and match the env's dims."""
    from sb3_helios.baselines import FlatActionPrior

    if prior is None:
        raise HeliosError(
            "--algo flat_prior needs --prior FLAT_PRIOR.pt (written by `helios-sb3 pretrain --config flat_prior`, "
            "e.g. runs/flat/flat_prior.pt)"
        )
    model = FlatActionPrior.load(prior)
    if (model.obs_dim, model.action_dim) != (obs_dim, action_dim):
        raise HeliosError(
            f"flat prior {str(prior)!r} has obs_dim={model.obs_dim}, action_dim={model.action_dim} but the env has "
            f"obs_dim={obs_dim}, action_dim={action_dim}; pretrain it on data of this env"
        )
    return model


def dataset_record(dataset: Any) -> str:
    """How ``args.yml`` records a dataset: the absolute path of a directory, else the Minari id."""
    path = Path(str(dataset))
    return str(path.resolve()) if path.is_dir() else str(dataset)


def check_skill_model_dims(model: Any, obs_dim: int, action_dim: int, source: str) -> None:
    if (model.obs_dim, model.action_dim) != (obs_dim, action_dim):
        raise HeliosError(
            f"skill model {source!r} has obs_dim={model.obs_dim}, action_dim={model.action_dim} but the env has "
            f"obs_dim={obs_dim}, action_dim={action_dim}; pretrain a skill model on data of this env"
        )


def kitchen_dims(env_kwargs: Mapping[str, Any]) -> tuple[int, int]:
    """(obs_dim, action_dim) of the flat kitchen env."""
    env = make_kitchen_env(**env_kwargs)
    try:
        return int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    finally:
        env.close()


# --------------------------------------------------------------------------- callbacks
def atomic_save_model(model: BaseAlgorithm, path: str | os.PathLike) -> None:
    """``model.save`` through a temporary file: a crash never leaves a truncated zip."""
    with atomic_path(path) as tmp:
        model.save(tmp)


def atomic_save_replay_buffer(model: BaseAlgorithm, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        model.save_replay_buffer(tmp)  # type: ignore[attr-defined]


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


class AtomicCheckpointCallback(CheckpointCallback):
    """CheckpointCallback with atomic writes; keeps only the newest replay buffer (each can be GBs).

    The buffer is written before the model, so a checkpoint zip implies its buffer is complete.
    """

    def _on_training_start(self) -> None:
        # --resume from a save on the grid whose checkpoint the interruption cut short: write it now.
        if self.n_calls > 0 and self.n_calls % self.save_freq == 0 and not Path(self._checkpoint_path(extension="zip")).exists():
            self._on_step()

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
                buffer_path = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
                atomic_save_replay_buffer(self.model, buffer_path)
                for old in buffer_path.parent.glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                    if old != buffer_path:
                        old.unlink(missing_ok=True)
            atomic_save_model(self.model, self._checkpoint_path(extension="zip"))
            if self.verbose >= 2:
                print(f"Saving model checkpoint to {self._checkpoint_path(extension='zip')}")
        return True


class SaveBestModel(BaseCallback):
    """Called by EvalCallback on a new best mean reward: write ``best_model.zip`` atomically."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        atomic_save_model(self.model, self.path)
        return True


class SubtaskEvalCallback(EvalCallback):
    """EvalCallback that also records subtasks completed per episode and the all-tasks success rate.

    ``evaluations.npz`` holds the standard ``timesteps`` (agent steps), ``results``,
    ``ep_lengths`` (env steps, from the inner Monitor) and ``successes``, plus ``subtasks``;
    it is replaced atomically after each evaluation.

    :param n_tasks: number of tasks of the env; an episode succeeds when all are done.
    :param save_path: the run folder (``evaluations.npz``, ``best_model.zip``).
    :param previous: an earlier ``evaluations.npz`` of this run to continue (``--resume``).
    """

    def __init__(
        self,
        eval_env: VecEnv,
        n_tasks: int,
        save_path: Path,
        previous: Path | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            eval_env,
            callback_on_new_best=SaveBestModel(save_path / "best_model.zip"),
            log_path=str(save_path),
            best_model_save_path=None,
            **kwargs,
        )
        self.n_tasks = int(n_tasks)
        self.npz_path = save_path / "evaluations.npz"
        # SB3 writes its npz non-atomically; let it write a scratch file we then publish.
        self.log_path = str(save_path / ".evaluations_scratch")
        self.evaluations_subtasks: list[list[int]] = []
        self._episode_subtasks: list[int] = []
        if previous is not None and previous.is_file():
            self._load_previous(previous)

    def _load_previous(self, path: Path) -> None:
        with np.load(path) as old:
            self.evaluations_timesteps = [int(t) for t in old["timesteps"]]
            self.evaluations_results = [list(r) for r in old["results"]]
            self.evaluations_length = [list(r) for r in old["ep_lengths"]]
            if "successes" in old:
                self.evaluations_successes = [list(r) for r in old["successes"]]
            if "subtasks" in old:
                self.evaluations_subtasks = [list(r) for r in old["subtasks"]]
        if self.evaluations_results:
            self.best_mean_reward = float(max(np.mean(r) for r in self.evaluations_results))

    def _on_training_start(self) -> None:
        super()._on_training_start()
        # --resume keeps the run's grid (issue 20, fault injection): points after the resumed
        # snapshot (a run killed past its last checkpoint) are trained again, so they are dropped
        # rather than doubled; a point the interruption cut short (killed during its evaluation,
        # or between its checkpoint and its evaluation) is evaluated now rather than lost.
        kept = sum(1 for t in self.evaluations_timesteps if t <= self.num_timesteps)
        if kept < len(self.evaluations_timesteps):
            for name in ("evaluations_timesteps", "evaluations_results", "evaluations_length",
                         "evaluations_successes", "evaluations_subtasks"):  # fmt: skip
                setattr(self, name, getattr(self, name)[:kept])
            self.best_mean_reward = float(max((np.mean(r) for r in self.evaluations_results), default=-np.inf))
        last = self.evaluations_timesteps[-1] if self.evaluations_timesteps else -1
        if self.eval_freq > 0 and self.n_calls > 0 and self.n_calls % self.eval_freq == 0 and last < self.num_timesteps:
            self._on_step()

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        # With a Monitor, evaluate_policy counts only dones that carry the "episode" record.
        if locals_["done"] and ("episode" in info or not locals_.get("is_monitor_wrapped", False)):
            count = tasks_completed(info)
            self._episode_subtasks.append(count)
            if "is_success" not in info:
                self._is_success_buffer.append(count >= self.n_tasks)
            # Recorded before EvalCallback dumps the logger; the last episode's mean stays.
            self.logger.record("eval/subtasks_completed", float(np.mean(self._episode_subtasks)))

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._episode_subtasks = []
        before = len(self.evaluations_timesteps)
        continue_training = super()._on_step()
        if len(self.evaluations_timesteps) > before:
            self.evaluations_subtasks.append(list(self._episode_subtasks))
            self._publish()
        return continue_training

    def _publish(self) -> None:
        arrays: dict[str, Any] = dict(
            timesteps=np.asarray(self.evaluations_timesteps),
            results=np.asarray(self.evaluations_results),
            ep_lengths=np.asarray(self.evaluations_length),
            subtasks=np.asarray(self.evaluations_subtasks),
        )
        if self.evaluations_successes:
            arrays["successes"] = np.asarray(self.evaluations_successes)
        with atomic_path(self.npz_path) as tmp:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)
        Path(f"{self.log_path}.npz").unlink(missing_ok=True)


class _ContinuedCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, started with the rows of an earlier ``progress.csv`` (``--resume``)."""

    def __init__(self, filename: str) -> None:
        previous = Path(filename).read_text() if Path(filename).is_file() else ""
        super().__init__(filename)
        if previous.strip():
            self.file.write(previous if previous.endswith("\n") else previous + "\n")
            self.file.flush()
            self.keys = previous.splitlines()[0].split(self.separator)


def make_logger(save_path: Path, verbose: int, continued: bool) -> Logger:
    """stdout (verbose >= 1) + ``progress.csv`` (+ TensorBoard when installed) in the run folder."""
    formats = ["stdout"] if verbose >= 1 else []
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    logger = configure(str(save_path), formats)
    csv_format = (_ContinuedCSVOutputFormat if continued else CSVOutputFormat)(str(save_path / "progress.csv"))
    logger.output_formats.append(csv_format)
    return logger


# --------------------------------------------------------------------------- the experiment
@dataclass
class TrainResult:
    """Where a run wrote its outputs and how far it got."""

    save_path: Path
    model_path: Path
    num_timesteps: int  # agent steps (skills for skill algos)
    env_steps: int  # env steps of the whole run (for flat SAC: of this process)
    horizon: int
    elapsed_s: float


def _dump_yaml(data: Mapping[str, Any], path: Path) -> None:
    atomic_write_text(yaml.safe_dump(yaml_safe(dict(data)), sort_keys=True), path)


def _skill_model_of(model: BaseAlgorithm) -> Any:
    skill_model = getattr(model, "skill_model", None)
    if skill_model is None:
        raise HeliosError("the loaded model has no skill model; is it a HeliosSAC zip?")
    return skill_model


_FAMILY_NAMES = {"helios": "a HeliosSAC (skill-space)", "flat_prior": "a FlatPriorSAC (flat-prior)", "sac": "a flat SAC"}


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
        what = _FAMILY_NAMES.get(kind, f"a {kind}")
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


def check_resume_matches(
    save_path: Path,
    saved: Mapping[str, Any],
    config: Mapping[str, Any],
    prior: Any = None,
    seed: int | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    tasks: Sequence[str] | None = None,
    dataset: Any = None,
) -> None:
    """Refuse ``--resume`` settings that differ from the run's own (``args.yml`` / ``config.yml``), as pretrain does."""
    diffs: list[str] = []
    if prior is not None and str(Path(prior).resolve()) != saved.get("prior"):
        diffs.append(f"--prior {str(prior)!r} (the run's: {saved.get('prior')!r})")
    if seed is not None and int(seed) != saved.get("seed"):
        diffs.append(f"--seed {seed} (the run's: {saved.get('seed')})")
    for key, value in (hyperparams or {}).items():
        if key != "n_timesteps" and yaml_safe(value) != config.get(key):
            diffs.append(f"-params {key}:{value!r} (the run's: {config.get(key)!r})")
    run_env = dict(saved.get("env_kwargs") or {})
    for key, value in (env_kwargs or {}).items():
        given = list(value) if key == "tasks" and isinstance(value, (list, tuple)) else value
        if key == "max_episode_steps":
            given = int_like(value, "max_episode_steps")
        if yaml_safe(given) != run_env.get(key):
            diffs.append(f"--env-kwargs {key}:{value!r} (the run's: {run_env.get(key)!r})")
    if tasks and list(tasks) != run_env.get("tasks"):
        diffs.append(f"--tasks {list(tasks)} (the run's: {run_env.get('tasks')})")
    if dataset is not None and dataset_record(dataset) != saved.get("dataset"):
        diffs.append(f"--dataset {str(dataset)!r} (the run's: {saved.get('dataset')!r})")
    if diffs:
        raise HeliosError(
            f"--resume continues {str(save_path)!r} with its own settings, but this call gives others: {'; '.join(diffs)}; "
            "drop them (only -n, --device, -P and --verbose may change) or start a new run without --resume"
        )


@dataclass
class RunPlan:
    """Every input of a run, checked and resolved; making it writes nothing."""

    algo: str
    env_id: str
    save_path: Path | None  # None: a new <env>_<N> folder is made when the run starts
    hyperparams: dict[str, Any]  # as config.yml records them (env-step units, strings kept)
    resolved: ResolvedHyperparams
    env_kwargs: dict[str, Any]
    seed: int
    horizon: int
    remaining: int  # agent steps still to train
    eval_calls: int
    save_calls: int
    args_record: dict[str, Any]
    skill_model: Any | None  # for a fresh skill-algo model
    model: BaseAlgorithm | None  # loaded from -i or the resumed checkpoint
    replay_buffer: Path | None
    previous_eval: Path | None
    flat_prior: Any | None = None  # the FlatActionPrior of a fresh flat_prior model
    dataset: Any | None = None  # the Minari id / directory a fresh bc model is cloned from


def plan_run(
    algo: str,
    env_id: str = KITCHEN_ENV_ID,
    prior: str | os.PathLike | None = None,
    n_timesteps: int | None = None,
    seed: int | None = None,
    config_file: str | os.PathLike | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    eval_freq: int = DEFAULT_EVAL_FREQ,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    save_freq: int = -1,
    log_folder: str | os.PathLike = "logs",
    trained_agent: str | os.PathLike | None = None,
    device: str = "auto",
    env_kwargs: Mapping[str, Any] | None = None,
    tasks: Sequence[str] | None = None,
    save_replay_buffer: bool = False,
    resume: bool = False,
    verbose: int = 1,
    dataset: Any | None = None,
) -> RunPlan:
    """Check and resolve the inputs of :func:`train` (which documents them); raises HeliosError on bad input."""
    check_algo(algo)
    check_env_id(env_id)
    # The shared validation path (sb3_helios.common.validate): before any file is read or made.
    check_output_dir(log_folder, "-f/--log-folder")
    device = check_device(device)
    seed = check_seed(seed)
    env_kwargs = check_env_kwargs(env_kwargs) if env_kwargs is not None else None
    eval_freq, save_freq = check_frequency(eval_freq, "--eval-freq"), check_frequency(save_freq, "--save-freq")
    save_path: Path | None = None
    snapshot: Snapshot | None = None
    saved: dict[str, Any] = {}
    if resume:
        if trained_agent is not None:
            raise HeliosError("--resume and -i exclude each other: -i starts a new run from a zip")
        log_path = Path(log_folder) / algo
        run_id = latest_run_id(log_path, env_id)
        if run_id == 0:
            raise HeliosError(f"nothing to resume: no {env_id}_<N> run in {str(log_path)!r}")
        save_path = log_path / f"{env_id}_{run_id}"
        saved = read_yaml(save_path / env_id / "args.yml", "run arguments")
        config = read_yaml(save_path / env_id / "config.yml", "run hyperparameters")
        if not isinstance(saved, dict) or not isinstance(config, dict):
            raise HeliosError(f"{str(save_path)!r} has damaged args.yml/config.yml; start a new run instead")
        snapshot = latest_snapshot(save_path, env_id, on_skip=lambda note: print(note, file=sys.stderr))
        if snapshot is None:
            raise HeliosError(f"{str(save_path)!r} has no checkpoint to resume from; train with --save-freq to write checkpoints")
        # The run's own settings; only the budget may change (other settings given here are refused).
        check_resume_matches(save_path, saved, config, prior, seed, hyperparams, env_kwargs, tasks, dataset)
        prior, seed, dataset = saved.get("prior"), saved.get("seed"), saved.get("dataset")
        eval_freq, eval_episodes = saved.get("eval_freq", eval_freq), saved.get("eval_episodes", eval_episodes)
        save_freq, save_replay_buffer = saved.get("save_freq", save_freq), saved.get("save_replay_buffer", False)
        env_kwargs, tasks = saved.get("env_kwargs"), None
        check_hyperparam_keys(algo, config, "the run's config.yml")
        merged = dict(config)
    else:
        merged = load_hyperparams(algo, env_id, config_file, hyperparams)
    if n_timesteps is not None:
        merged["n_timesteps"] = n_timesteps
    check_hyperparam_values(merged)
    seed = int(np.random.default_rng().integers(2**31 - 1)) if seed is None else int(seed)
    resolved_env_kwargs = default_env_kwargs(tasks, env_kwargs)
    if eval_episodes < 1 and eval_freq > 0:
        raise HeliosError(f"--eval-episodes must be >= 1; got {eval_episodes}")

    # The skill model / action prior: the zip's when continuing one, else --prior's; a loaded bc
    # model is not cloned again.
    obs_dim, action_dim = kitchen_dims(resolved_env_kwargs)
    start_from = snapshot.model_path if snapshot is not None else trained_agent
    model: BaseAlgorithm | None = None
    skill_model = flat_prior = None
    spec = get_method(algo)
    kind = prior_kind(algo)
    if start_from is not None:
        if prior is not None and trained_agent is not None and verbose >= 1 and kind is not None:
            print(f"note: -i {trained_agent} brings its own prior; --prior is not used")
        if dataset is not None and trained_agent is not None and verbose >= 1 and spec.needs_dataset:
            print(f"note: -i {trained_agent} continues a cloned policy; --dataset is not used")
        model = load_algorithm(algo, start_from, device=device)
        if kind == "skill":
            skill_model = _skill_model_of(model)
            check_skill_model_dims(skill_model, obs_dim, action_dim, str(start_from))
        elif kind == "flat":
            spec_dims = model.policy.flat_prior_spec  # type: ignore[attr-defined]
            if (int(spec_dims["obs_dim"]), int(spec_dims["action_dim"])) != (obs_dim, action_dim):
                raise HeliosError(f"{str(start_from)!r} acts on {spec_dims['obs_dim']}-D observations and "
                                  f"{spec_dims['action_dim']}-D actions but the env has {obs_dim} and {action_dim}")
    elif kind == "skill":
        skill_model = load_prior(prior, algo, obs_dim, action_dim)
    elif kind == "flat":
        flat_prior = load_flat_prior(prior, obs_dim, action_dim)
    elif spec.needs_dataset and dataset is None:
        raise HeliosError(f"--algo {algo} needs --dataset MINARI_ID_OR_DIR to clone the actor from (e.g. helios/kitchen-scripted-v2)")
    if kind is None and prior is not None and start_from is None:
        with_prior = ", ".join(name for name in METHODS if METHODS[name].prior is not None)
        raise HeliosError(f"--algo {algo} uses no prior; drop --prior (it is for {with_prior})")
    horizon = int(skill_model.horizon) if skill_model is not None else 1
    rh = resolve_hyperparams(merged, horizon)
    merged["n_timesteps"] = int_like(merged["n_timesteps"], "n_timesteps (-n)")
    # learn(reset_num_timesteps=False) counts on from the model's steps: --resume tops up to the
    # budget, -i trains the budget on top of the zip's steps (as RL Zoo's -i does).
    remaining = rh.total_timesteps - (snapshot.num_timesteps if snapshot is not None else 0)
    starts = rh.algo_kwargs.get("learning_starts")
    if start_from is None and isinstance(starts, int) and starts >= rh.total_timesteps:
        # SB3 trains once num_timesteps > learning_starts: this run would only collect its warm-up.
        print(f"warning: -n {merged['n_timesteps']} env steps ends within the warm-up (learning_starts: "
              f"{starts * horizon} env steps), so the saved model is never trained; pass a larger -n or "
              "-params learning_starts:<fewer env steps>", file=sys.stderr)  # fmt: skip
    eval_calls = env_steps_to_calls(int(eval_freq), horizon, rh.n_envs)
    save_calls = env_steps_to_calls(int(save_freq), horizon, rh.n_envs)
    if snapshot is not None and remaining <= 0 and not (
        resume and remaining == 0 and _grid_point_missing(save_path, snapshot.num_timesteps, eval_calls, save_calls, rh.n_envs)
    ):  # (a run stopped in its last step's callbacks resumes with no steps left: its last point is made)
        raise HeliosError(
            f"run {str(save_path)!r} is already at {snapshot.num_timesteps} of {rh.total_timesteps} agent steps "
            f"({merged['n_timesteps']} env steps); pass a larger -n to extend it"
        )
    if resume:
        args_record = dict(saved, n_timesteps=merged["n_timesteps"], agent_timesteps=rh.total_timesteps)
    else:
        args_record = {
            "algo": algo, "env": env_id, "prior": None if prior is None else str(Path(prior).resolve()),
            "n_timesteps": merged["n_timesteps"], "agent_timesteps": rh.total_timesteps, "skill_horizon": horizon,
            "seed": seed, "eval_freq": int(eval_freq), "eval_episodes": int(eval_episodes),
            "save_freq": int(save_freq), "save_replay_buffer": bool(save_replay_buffer),
            "log_folder": str(log_folder), "config_file": None if config_file is None else str(config_file),
            "trained_agent": None if trained_agent is None else str(trained_agent), "device": device,
            "env_kwargs": resolved_env_kwargs,
            "dataset": dataset_record(dataset) if spec.needs_dataset and dataset is not None and start_from is None else None,
        }  # fmt: skip
    if snapshot is not None:
        buffer = snapshot.replay_buffer_path
    else:
        buffer = None if trained_agent is None else Path(trained_agent).parent / "replay_buffer.pkl"
    return RunPlan(
        algo=algo, env_id=env_id, save_path=save_path, hyperparams=merged, resolved=rh,
        env_kwargs=resolved_env_kwargs, seed=seed, horizon=horizon, remaining=remaining,
        eval_calls=eval_calls, save_calls=save_calls,
        args_record=args_record, skill_model=skill_model if model is None else None, model=model,
        replay_buffer=buffer if buffer is not None and buffer.is_file() else None,
        previous_eval=None if save_path is None else save_path / "evaluations.npz",
        flat_prior=flat_prior if model is None else None, dataset=dataset if model is None else None,
    )  # fmt: skip


def train(
    algo: str,
    env_id: str = KITCHEN_ENV_ID,
    prior: str | os.PathLike | None = None,
    n_timesteps: int | None = None,
    seed: int | None = None,
    config_file: str | os.PathLike | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    eval_freq: int = DEFAULT_EVAL_FREQ,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    save_freq: int = -1,
    log_folder: str | os.PathLike = "logs",
    progress_bar: bool = False,
    trained_agent: str | os.PathLike | None = None,
    device: str = "auto",
    env_kwargs: Mapping[str, Any] | None = None,
    tasks: Sequence[str] | None = None,
    save_replay_buffer: bool = False,
    resume: bool = False,
    verbose: int = 1,
    log_interval: int = -1,
    callback: BaseCallback | Sequence[BaseCallback] | None = None,
    dataset: Any | None = None,
    refill: str = "policy",
    overlap: bool = False,
) -> TrainResult:
    """Run one Phase II experiment in the RL Zoo layout; returns where it wrote.

    Step counts (``n_timesteps``, ``eval_freq``, ``save_freq``) are env steps (module docstring).

    :param prior: skill model (``skill_model.pt``) for helios / spirl / ssp; the action prior
        (``flat_prior.pt``) for flat_prior.
    :param hyperparams: ``-params`` overrides of the config entry.
    :param eval_freq: evaluate (deterministic, ``eval_episodes`` episodes) every this many env
        steps; <= 0 disables.
    :param save_freq: checkpoint every this many env steps; <= 0 disables.
    :param trained_agent: continue training this zip (``-i``) for ``n_timesteps`` more env
        steps, in a new run folder (with ``replay_buffer.pkl`` beside it, if there is one).
    :param tasks: kitchen tasks (``--tasks``); they win over ``env_kwargs['tasks']``.
    :param resume: continue the latest ``<env>_<N>`` run of ``algo`` from its newest snapshot
        (and replay buffer) to the run's budget, or ``n_timesteps`` if given; the other
        settings come from its ``args.yml`` and ``config.yml``.
    :param callback: extra SB3 callbacks (library use), run after the built-in ones.
    :param refill: how a continued run without its replay buffer refills it before training resumes
        (:func:`defer_training_to_refill`): ``"policy"`` acts with the current policy (the skill
        methods; bc's warm-up is its policy anyway), ``"warmup"`` as a new run's warm-up does.
    :param dataset: for bc: the Minari id or dataset directory the actor is cloned from (not
        used by ``-i`` / ``resume``, whose zip holds the cloned policy).
    :param overlap: step the train env in a worker process while the gradient step runs
        (:mod:`sb3_helios.helios_sac.overlap`: the first action of each rollout comes from the
        policy one update earlier); False (default) is SB3's exact loop.
    """
    check_refill(refill)
    plan = plan_run(
        algo, env_id, prior, n_timesteps, seed, config_file, hyperparams, eval_freq, eval_episodes, save_freq,
        log_folder, trained_agent, device, env_kwargs, tasks, save_replay_buffer, resume, verbose, dataset=dataset,
    )  # fmt: skip
    set_random_seed(plan.seed, using_cuda=torch.cuda.is_available())
    if plan.save_path is not None:  # a resumed run: the leftovers of its interrupted atomic writes go
        clean_stale_tmp(plan.save_path)
        clean_stale_tmp(plan.save_path / env_id)
    save_path = plan.save_path if plan.save_path is not None else new_run_dir(log_folder, algo, env_id)
    rh, model = plan.resolved, plan.model
    started = False
    train_env = eval_env = None
    try:
        # 1. Envs: Monitor inside the skill wrapper, so episode stats are env-level.
        spec = get_method(algo)
        if not spec.is_skill:
            wrap = None
        elif model is not None:
            wrap = model_wrapper(model)  # the latent map the loaded policy was trained with
        else:
            wrap = skill_wrapper(plan.skill_model, **rh.wrapper_kwargs)
        # --- overlap (issue 17): the train env in worker processes ---
        from sb3_helios.helios_sac.overlap import enable_overlap, subproc_vec_env

        train_env = make_vec_env(plan.env_kwargs, rh.n_envs, plan.seed, wrap, monitor_dir=save_path, override_existing=not resume,
                                 vec_env_cls=subproc_vec_env if overlap else DummyVecEnv)  # fmt: skip
        eval_env = make_vec_env(plan.env_kwargs, 1, plan.seed + 10_000, wrap)

        # 2. The model: new, or loaded and given the new envs (and its replay buffer).
        if model is None:
            prior_artifact = plan.skill_model if spec.is_skill else plan.flat_prior
            model = spec.make_model(train_env, rh.policy, prior=prior_artifact, dataset=plan.dataset, verbose=verbose,
                                    seed=plan.seed, device=device, **rh.algo_kwargs)  # fmt: skip
        else:
            model.set_env(train_env, force_reset=True)
            if not resume:
                _apply_continuation_hyperparams(model, rh.algo_kwargs)
            model.set_random_seed(plan.seed)
            if plan.replay_buffer is not None:
                load_replay_buffer_checked(model, plan.replay_buffer)
                if verbose >= 1:
                    print(f"Loaded replay buffer {plan.replay_buffer}")
            else:
                warmup = defer_training_to_refill(model, rh.algo_kwargs, refill)
                if verbose >= 1 and warmup > 0:
                    source = "the policy's" if getattr(model, "policy_refill", False) else "warm-up"
                    print(f"No replay buffer to load: {warmup} steps of {source} actions refill it before training "
                          f"resumes (at {model.learning_starts} agent steps)")  # fmt: skip
        if overlap:
            enable_overlap(model)  # --- overlap (issue 17) ---
        model.set_logger(make_logger(save_path, verbose, continued=resume))

        # 3. The record of the run, then the callbacks.
        params_path = save_path / env_id
        params_path.mkdir(parents=True, exist_ok=True)
        _dump_yaml(plan.args_record, params_path / "args.yml")
        _dump_yaml(plan.hyperparams, params_path / "config.yml")
        # Env steps and subtasks per episode in the logs (HeliosSAC keeps the count in its zip).
        progress = SkillStatsCallback(stats_window_size=model._stats_window_size)
        callbacks: list[BaseCallback] = [progress]
        if plan.save_calls > 0:
            callbacks.append(AtomicCheckpointCallback(
                plan.save_calls, str(save_path), CHECKPOINT_PREFIX,
                save_replay_buffer=bool(plan.args_record.get("save_replay_buffer")),
            ))  # fmt: skip
        if plan.eval_calls > 0:
            callbacks.append(SubtaskEvalCallback(
                eval_env, len(plan.env_kwargs["tasks"]), save_path, previous=plan.previous_eval,
                n_eval_episodes=int(plan.args_record["eval_episodes"]), eval_freq=plan.eval_calls,
                deterministic=True, verbose=verbose, warn=False,
            ))  # fmt: skip

        if resume:
            # The run's schedule: a callback counts its calls from 0, so a run resumed at an agent step
            # between two grid points would evaluate and checkpoint off the grid (resume + k * freq).
            # One call = n_envs agent steps; the calls made before the interruption are counted in.
            for periodic in callbacks[1:]:
                periodic.n_calls = int(model.num_timesteps) // rh.n_envs
        if callback is not None:
            callbacks.extend([callback] if isinstance(callback, BaseCallback) else list(callback))

        # 4. Learn, then save (also on Ctrl-C or SIGTERM, as RL Zoo does on Ctrl-C).
        if verbose >= 1:
            unit = f"skills of L = {plan.horizon} env steps" if plan.horizon > 1 else "env steps"
            print(f"Training {algo} on {env_id} for {plan.remaining} {unit} (<= {plan.remaining * plan.horizon} env steps) -> {save_path}")
        learn_kwargs: dict[str, Any] = {"callback": CallbackList(callbacks), "progress_bar": progress_bar}
        if log_interval > 0:
            learn_kwargs["log_interval"] = log_interval
        if plan.model is not None:
            learn_kwargs["reset_num_timesteps"] = False
        keep_buffer = bool(plan.args_record.get("save_replay_buffer"))
        start = time.perf_counter()
        started = True
        with terminate_as_interrupt():  # `kill` (SIGTERM) saves too, as in a benchmark's workers
            try:
                model.learn(plan.remaining, **learn_kwargs)
            except KeyboardInterrupt:
                # With its replay buffer always (README): `--resume` continues where it stopped, no refill.
                _save_final(model, save_path, env_id, True)
                print(f"Interrupted: saved {save_path / (env_id + '.zip')}; `--resume` continues", file=sys.stderr)
                raise
        elapsed = time.perf_counter() - start
        model_path = _save_final(model, save_path, env_id, keep_buffer)
    except BaseException:
        if not started and plan.save_path is None and save_path.is_dir():
            shutil.rmtree(save_path, ignore_errors=True)  # nothing trained yet: leave no empty run folder
        raise
    finally:
        for env in (train_env, eval_env):
            if env is not None:
                env.close()
        if model is not None and getattr(model, "_logger", None) is not None:
            model.logger.close()  # progress.csv (and TensorBoard) closed: no unclosed-file warning
    if verbose >= 1:
        print(f"Saved {model_path} ({model.num_timesteps} agent steps, {progress.num_env_steps} env steps, {elapsed:.0f} s)")
    return TrainResult(save_path, model_path, int(model.num_timesteps), progress.num_env_steps, plan.horizon, elapsed)


#: Hyperparameters of the new run's config that ``-i`` applies to the loaded model (the rest,
#: network shapes, buffer size and gamma (also in the replay buffer), are fixed by the zip).
CONTINUATION_KEYS = ("learning_rate", "learning_starts", "batch_size", "tau", "train_freq", "gradient_steps",
                     "target_update_interval")  # fmt: skip


def defer_training_to_refill(model: BaseAlgorithm, algo_kwargs: Mapping[str, Any], refill: str = "policy") -> int:
    """Make a loaded model without its replay buffer collect a warm-up before it trains again; returns its length.

    SB3 trains once ``num_timesteps > learning_starts``, which a loaded model is already past, so
    it would fit its critic to a buffer of one transition, then a few. Instead the model first
    collects the config's ``learning_starts`` agent steps (at least one batch). ``refill="policy"``
    acts with the current policy (:class:`HeliosSAC`'s ``policy_refill``; SB3's SAC has no such
    option and keeps its uniform warm-up); ``"warmup"`` acts as a new run's warm-up does (the prior
    for the skill methods, the cloned policy for bc). A prior-sampled refill does ~0.7 of the 4
    subtasks where a 500 k-step policy does ~3.2, and training on it cost two evaluation dips in
    the 1 M extensions (``docs/results.md``).
    """
    check_refill(refill)
    if hasattr(model, "policy_refill"):
        model.policy_refill = refill == "policy"  # type: ignore[attr-defined]
    if model.num_timesteps <= 0 or not hasattr(model, "learning_starts"):
        return 0
    warmup = max(int(algo_kwargs.get("learning_starts", 0)), int(getattr(model, "batch_size", 1)))
    model.learning_starts = model.num_timesteps + warmup  # type: ignore[attr-defined]
    return warmup


def _apply_continuation_hyperparams(model: BaseAlgorithm, algo_kwargs: Mapping[str, Any]) -> None:
    for key in CONTINUATION_KEYS:
        if key in algo_kwargs:
            setattr(model, key, algo_kwargs[key])
    if "learning_rate" in algo_kwargs:
        model._setup_lr_schedule()
    if "train_freq" in algo_kwargs:
        model._convert_train_freq()  # type: ignore[attr-defined]


def _save_final(model: BaseAlgorithm, save_path: Path, env_id: str, save_replay_buffer: bool) -> Path:
    buffer_path = save_path / "replay_buffer.pkl"
    if save_replay_buffer and getattr(model, "replay_buffer", None) is not None:
        atomic_save_replay_buffer(model, buffer_path)
    else:  # an interrupt's buffer would not match the newer zip: a later --resume must not load it
        buffer_path.unlink(missing_ok=True)
    model_path = save_path / f"{env_id}.zip"
    atomic_save_model(model, model_path)
    return model_path
