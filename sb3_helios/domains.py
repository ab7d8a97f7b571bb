"""The registry of domains (the twin of :mod:`sb3_helios.methods`): one frozen :class:`DomainSpec` per environment.

``train``, ``evaluate``, ``bench``, ``collect``, ``pretrain`` and the zoo plugin look an env id up
here instead of assuming one env: its factory and default kwargs (and how to check them), the
observation view the skill networks see (the factory's), the tasks whose completion evaluation
counts, the default play data and its collector, the pretrain config of each prior and the id of
its skill-level zoo env. A new domain is one :func:`register_domain` call, its configs (an entry
keyed by its env id in ``zoo_configs/<algo>.yml``, ``zoo_configs/pretrain/<config>.yml``) and its
collector. Any other Gymnasium id (``Pendulum-v1``, ``my_package:MyEnv-v0``) gets the generic spec of
:func:`generic_domain`: the env as registered, its ``observation`` entry if the observation is a
dict, success from ``info['success']`` / ``info['is_success']``.
"""

from __future__ import annotations

import functools
import importlib
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sb3_helios.common.errors import HeliosError

if TYPE_CHECKING:  # the registry stays light: CLI parsers list its ids without importing an env
    import gymnasium as gym

EnvFactory = Callable[..., "gym.Env"]
#: The task of a domain without a task list: the episode succeeded (``info['success']``).
SUCCESS_TASK = "success"


def _import(path: str | Callable[..., Any]) -> Any:
    """The object at ``"module:name"`` (a callable given as itself)."""
    if callable(path):
        return path
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class DomainSpec:
    """Everything the commands need to know about one environment.

    :param name: a short name (``kitchen``), used in ids and file names.
    :param env_id: the Gymnasium id that selects it (``--env``).
    :param factory: ``"module:function"`` (imported on use) or a callable: ``factory(**env_kwargs)`` makes
        the env every learner sees (flat observations).
    :param default_env_kwargs: the kwargs a run starts from (``--env-kwargs`` entries override them).
    :param kwargs_check: ``"module:function"``: ``function(env_kwargs, name) -> dict`` checks and
        normalises ``--env-kwargs`` before any work (None: any mapping).
    :param task_key: the env kwarg listing the tasks (``--tasks``; the kitchen's ``tasks``). None: one task,
        :data:`SUCCESS_TASK`.
    :param info_wrapper: ``"module:Class"``: the wrapper adding ``info['tasks_completed']`` and
        ``info['subtasks']`` that training and evaluation count.
    :param dataset_id: the default play data (``collect``, ``pretrain``, ``bench``); None: the user's.
    :param collector: ``"module:function"`` making ``dataset_id`` (:func:`collect` documents its arguments).
    :param prior_configs: the packaged pretrain config of each prior (:data:`sb3_helios.methods.PRIORS` name).
    :param zoo_env_id: its skill-level env of the rl_zoo3 plugin (None: none).
    :param label: its name in reports.
    :param paper: whether the paper's figures (:attr:`sb3_helios.methods.MethodSpec.paper_result`) are for it.
    :param zero_shot_tasks: the task list of the paper's zero-shot claim (its default tasks and the new ones), which
        the report's section on the tasks beyond the default ones cites (on the :attr:`paper` domain; empty: none).
    :param obs_feature_sets: named subsets of its observation vector a pretrain config may give as
        ``net.obs_features`` (the kitchen's ``kitchen_positions``); names are unique across domains.
    """

    name: str
    env_id: str
    factory: str | EnvFactory
    default_env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    kwargs_check: str | None = None
    task_key: str | None = None
    info_wrapper: str = "sb3_helios.envs.observation:SuccessInfo"
    dataset_id: str | None = None
    collector: str | None = None
    prior_configs: Mapping[str, str] = field(default_factory=dict)
    zoo_env_id: str | None = None
    label: str = ""
    paper: bool = False
    zero_shot_tasks: tuple[str, ...] = ()
    obs_feature_sets: Mapping[str, tuple[int, ...]] = field(default_factory=dict)

    # --------------------------------------------------------------- kwargs and tasks
    def check_env_kwargs(self, env_kwargs: Mapping[str, Any] | None, name: str = "--env-kwargs") -> dict[str, Any]:
        """``env_kwargs`` checked and normalised by the domain's rule (one line naming a bad key or value)."""
        kwargs = dict(env_kwargs or {})
        if self.kwargs_check is not None:
            kwargs = dict(_import(self.kwargs_check)(kwargs, name))
        return kwargs

    def env_kwargs(self, env_kwargs: Mapping[str, Any] | None = None, tasks: Sequence[str] | None = None) -> dict[str, Any]:
        """The run's kwargs: :attr:`default_env_kwargs`, then ``env_kwargs``, then ``tasks`` (``--tasks`` wins), checked."""
        kwargs = {**dict(self.default_env_kwargs), **dict(env_kwargs or {})}
        if tasks:
            if self.task_key is None:
                raise HeliosError(f"--tasks is for envs with a task list; {self.env_id} has none (drop --tasks)")
            kwargs[self.task_key] = list(tasks)
        if self.task_key is not None and isinstance(kwargs.get(self.task_key), str):
            kwargs[self.task_key] = [kwargs[self.task_key]]
        return self.check_env_kwargs(kwargs)

    def task_names(self, env_kwargs: Mapping[str, Any] | None = None) -> tuple[str, ...]:
        """The tasks evaluation counts (an episode succeeds when it completes them all)."""
        if self.task_key is None:
            return (SUCCESS_TASK,)
        kwargs = {**dict(self.default_env_kwargs), **dict(env_kwargs or {})}
        return tuple(kwargs[self.task_key])

    # --------------------------------------------------------------- envs
    def make_env(self, **env_kwargs: Any) -> gym.Env:
        """The env the learners see (flat observations), from ``env_kwargs`` as given."""
        return _import(self.factory)(**env_kwargs)

    def task_info(self, env: gym.Env) -> gym.Env:
        """``env`` inside :attr:`info_wrapper` (``info['tasks_completed']``, ``info['subtasks']``)."""
        return _import(self.info_wrapper)(env)

    def make_scored_env(self, **env_kwargs: Any) -> gym.Env:
        """:meth:`make_env` inside :attr:`info_wrapper`: the env training and evaluation count tasks on."""
        return self.task_info(self.make_env(**env_kwargs))

    def dims(self, env_kwargs: Mapping[str, Any] | None = None) -> tuple[int, int]:
        """(obs_dim, action_dim) of the flat env, once it has made, reset and stepped with these kwargs.

        The reset and the one step (the action space's midpoint; no random number drawn) make a kwarg the env rejects
        only when it runs (a maze map without a goal cell, a value of the wrong type) fail here, in one line, before
        any run folder exists.
        """
        import warnings

        import gymnasium as gym
        import numpy as np

        kwargs = self.env_kwargs(env_kwargs)
        env = None
        try:
            env = self.make_env(**kwargs)
            obs_space, action_space = env.observation_space, env.action_space
            if getattr(obs_space, "shape", None) is None or len(obs_space.shape) != 1:
                raise HeliosError(f"{self.env_id}: observations must be flat vectors for sb3-helios; got {obs_space}")
            if not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1:
                raise HeliosError(f"{self.env_id}: actions must be a continuous Box vector for sb3-helios; got {action_space}")
            low, high = np.nan_to_num(action_space.low, nan=0.0), np.nan_to_num(action_space.high, nan=0.0)
            with warnings.catch_warnings():  # (the env checker's notes come with the run's own env, not this probe's)
                warnings.simplefilter("ignore")
                env.reset(seed=0)
                env.step(np.clip((low + high) / 2, -1e6, 1e6).astype(action_space.dtype))
            return int(obs_space.shape[0]), int(action_space.shape[0])
        except HeliosError:
            raise
        except Exception as err:  # the env's own error, from its constructor, reset or step
            shown = ", ".join(f"{k}: {v!r}" for k, v in kwargs.items()) or "no kwargs"
            raise HeliosError(f"{self.env_id} fails with {shown} ({_error_text(err)}); fix --env-kwargs") from None
        finally:
            if env is not None:
                env.close()

    def prior_config(self, prior: str) -> str:
        """The packaged pretrain config of ``prior`` on this domain."""
        try:
            return self.prior_configs[prior]
        except KeyError:
            raise HeliosError(
                f"{self.env_id} has no packaged pretrain config for the {prior!r} prior; pretrain one with "
                f"`helios-sb3 pretrain --config <your.yml>` and pass it as the prior"
            ) from None

    def collect(self, out: str | None = None, **kwargs: Any) -> dict[str, Any]:
        """Make the domain's play data (``out``: default :attr:`dataset_id`): ``collector(out, **kwargs)``."""
        if self.collector is None:
            raise HeliosError(f"{self.env_id} has no play-data collector; bring a Minari dataset (--dataset)")
        return _import(self.collector)(out or self.dataset_id, **kwargs)


DOMAINS: dict[str, DomainSpec] = {}
#: The domain of every command's default ``--env``.
DEFAULT_DOMAIN = "kitchen"


def register_domain(spec: DomainSpec) -> DomainSpec:
    """Add (or replace) a domain; its env id and its feature-set names must be new or its own."""
    for other in DOMAINS.values():
        if other.name == spec.name:
            continue
        if other.env_id == spec.env_id:
            raise HeliosError(f"domain {spec.name!r}: env id {spec.env_id!r} is already domain {other.name!r}")
        shared = sorted(set(other.obs_feature_sets) & set(spec.obs_feature_sets))
        if shared:
            raise HeliosError(f"domain {spec.name!r}: obs feature set(s) {shared} already belong to domain {other.name!r}")
    DOMAINS[spec.name] = spec
    return spec


def unregister_domain(name: str) -> None:
    """Remove a domain (tests register toy ones)."""
    DOMAINS.pop(name, None)


def registered_env_ids() -> tuple[str, ...]:
    """The env ids of the registered domains, in registration order."""
    return tuple(spec.env_id for spec in DOMAINS.values())


def _error_text(err: BaseException) -> str:
    """``Type: message`` of an env's error; a bare ``assert`` says the line that failed (it has no message)."""
    if str(err):
        return f"{type(err).__name__}: {err}"
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    return f"{type(err).__name__} at {frames[-1].line!r}" if frames and frames[-1].line else type(err).__name__


def _ensure_registered(env_id: str) -> bool:
    """Whether Gymnasium knows ``env_id`` (gymnasium-robotics' ids registered on demand)."""
    import gymnasium as gym

    env_id = canonical_env_id(env_id)
    if env_id not in gym.registry:
        try:
            import gymnasium_robotics

            gym.register_envs(gymnasium_robotics)
        except ImportError:
            pass
    return env_id in gym.registry


def obs_feature_sets() -> dict[str, tuple[int, ...]]:
    """Every registered domain's named observation subsets (``net.obs_features`` names), by name."""
    return {name: tuple(indices) for spec in DOMAINS.values() for name, indices in spec.obs_feature_sets.items()}


def canonical_env_id(env_id: str) -> str:
    """``env_id`` without a ``module:`` prefix, the module imported (it registers the env), as rl_zoo3 does.

    Run folders and zips are named by this id (``logs/<algo>/<id>_<N>/<id>.zip``).
    """
    module, sep, name = str(env_id).rpartition(":")
    if not sep:
        return str(env_id)
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise HeliosError(f"--env {env_id}: cannot import {module!r} to register it ({exc})") from None
    return name


def generic_domain(env_id: str) -> DomainSpec:
    """The spec of an env id no domain registers: the env as Gymnasium makes it, success from its ``info``."""
    if not _ensure_registered(env_id):
        raise HeliosError(
            f"unknown env id {env_id!r}: not registered with Gymnasium; use one of {', '.join(registered_env_ids())}, "
            "a registered id, or 'your_module:YourEnv-v0' (the module registers it)"
        )
    from sb3_helios.envs.observation import make_generic_env

    return DomainSpec(
        name=env_id.replace("/", "-").replace(":", "-"),
        env_id=env_id,
        factory=functools.partial(make_generic_env, env_id),
        kwargs_check="sb3_helios.envs.observation:check_generic_kwargs",
        label=env_id,
    )


def get_domain(env_id: str) -> DomainSpec:
    """The domain of ``env_id``: a registered one, else the generic spec (one-line HeliosError for an unknown id)."""
    env_id = canonical_env_id(env_id)
    for spec in DOMAINS.values():
        if spec.env_id == env_id:
            return spec
    return generic_domain(env_id)


def default_domain() -> DomainSpec:
    """The domain of a command run without ``--env``: :data:`DEFAULT_DOMAIN`."""
    return DOMAINS[DEFAULT_DOMAIN]


def domain_by_name(name: str) -> DomainSpec:
    """A registered domain by its short name."""
    try:
        return DOMAINS[name]
    except KeyError:
        raise HeliosError(f"unknown domain {name!r}; choose one of: {', '.join(DOMAINS)}") from None


def domain_of_dataset(dataset_id: str) -> DomainSpec | None:
    """The registered domain whose default play data (or a version of it) is ``dataset_id``."""
    for spec in DOMAINS.values():
        if spec.dataset_id is not None and dataset_id.rsplit("-v", 1)[0] == spec.dataset_id.rsplit("-v", 1)[0]:
            return spec
    return None


def default_datasets() -> tuple[str, ...]:
    """Every domain's default play data (collected when named and missing)."""
    return tuple(spec.dataset_id for spec in DOMAINS.values() if spec.dataset_id and spec.collector)


def ensure_play_data(dataset: Any = None, env_id: str | None = None, progress: bool = True) -> Any:
    """``dataset``, collecting once each domain's default play data it names that is missing; None: ``env_id``'s default.

    Any other dataset is left as it is (a missing one is the caller's check, before any collection).
    """
    from sb3_helios.data.minari_data import is_several
    from sb3_helios.data.minari_io import dataset_exists, resolve_output

    if dataset is None:
        domain = default_domain() if env_id is None else get_domain(env_id)
        if domain.dataset_id is None:
            raise HeliosError(f"{domain.env_id} has no default play data: pass --dataset (a Minari id or directory)")
        dataset = domain.dataset_id
    for name in dataset if is_several(dataset) else [dataset]:
        domain = domain_of_dataset(str(name))
        if domain is not None and str(name) == domain.dataset_id and not dataset_exists(resolve_output(str(name))[1]):
            domain.collect(str(name), workers=max(1, min(4, os.cpu_count() or 1)), progress=progress)
    return dataset


def dataset_domain(dataset: Any) -> DomainSpec | None:
    """The registered domain of a dataset: by its id, else by the env its Minari metadata names (None: neither)."""
    from sb3_helios.data.minari_data import dataset_env_id, is_several

    first = dataset[0] if is_several(dataset) else dataset
    by_name = domain_of_dataset(str(first)) if isinstance(first, (str, os.PathLike)) else None
    if by_name is not None:
        return by_name
    env_id = dataset_env_id(first)
    return next((spec for spec in DOMAINS.values() if spec.env_id == env_id), None)


from sb3_helios.envs import kitchen, pointmaze  # noqa: E402  (their constants; gymnasium, no env made)

register_domain(DomainSpec(
    name="kitchen", env_id=kitchen.KITCHEN_ENV_ID, factory="sb3_helios.envs.kitchen:make_kitchen_env",
    default_env_kwargs={"tasks": list(kitchen.DEFAULT_TASKS), "max_episode_steps": kitchen.DEFAULT_MAX_EPISODE_STEPS},
    kwargs_check="sb3_helios.envs.kitchen:check_kitchen_kwargs", task_key="tasks",
    info_wrapper="sb3_helios.envs.kitchen:SubtaskInfo", dataset_id="helios/kitchen-scripted-v2",
    collector="sb3_helios.data.kitchen_collect:collect_dataset",
    prior_configs={"helios": "kitchen", "spirl": "spirl", "flat_prior": "flat_prior"},
    zoo_env_id="HeliosKitchenSkill-v0", label="Franka Kitchen", paper=True, zero_shot_tasks=kitchen.ZERO_SHOT_TASKS,
    obs_feature_sets=kitchen.OBS_FEATURE_SETS,
))  # fmt: skip
register_domain(DomainSpec(
    name="pointmaze", env_id=pointmaze.POINTMAZE_ENV_ID, factory="sb3_helios.envs.pointmaze:make_pointmaze_env",
    default_env_kwargs={"max_episode_steps": pointmaze.TARGET_EPISODE_STEPS},
    kwargs_check="sb3_helios.envs.pointmaze:check_pointmaze_kwargs", dataset_id="helios/pointmaze-large-v0",
    collector="sb3_helios.data.pointmaze_play:collect_pointmaze_dataset",
    prior_configs={"helios": "pointmaze", "spirl": "pointmaze_spirl", "flat_prior": "pointmaze_flat_prior"},
    zoo_env_id="HeliosPointMazeSkill-v0", label="PointMaze (Large, far corners)",
))  # fmt: skip
