"""Training envs: the domain's env -> its task info -> Monitor -> the skill wrapper (skill methods), and the priors they need.

The evaluation env is the protocol's (:func:`sb3_helios.training.evaluation.make_eval_env`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_helios.common.errors import HeliosError
from sb3_helios.domains import DomainSpec, default_domain, get_domain
from sb3_helios.envs.kitchen import SubtaskInfo  # noqa: F401  (its home before domains; imported from here by users)
from sb3_helios.methods import PRIORS, get_method, method_names, prior_kind


def env_domain(env_id: str | None = None) -> DomainSpec:
    """The domain of ``env_id`` (:mod:`sb3_helios.domains`; None: the default domain)."""
    return default_domain() if env_id is None else get_domain(env_id)


def default_env_kwargs(
    tasks: Sequence[str] | None = None, env_kwargs: Mapping[str, Any] | None = None, env_id: str | None = None
) -> dict[str, Any]:
    """The run's env kwargs: the domain's defaults (the kitchen's tasks and 280 steps), then ``env_kwargs``, then ``tasks``."""
    return env_domain(env_id).env_kwargs(env_kwargs, tasks)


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


def make_vec_env(
    env_kwargs: Mapping[str, Any],
    n_envs: int,
    seed: int,
    wrap: EnvWrapper | None = None,
    monitor_dir: Path | None = None,
    override_existing: bool = True,
    vec_env_cls: Callable[[list[Callable[[], gym.Env]]], VecEnv] = DummyVecEnv,
    env_id: str | None = None,
) -> VecEnv:
    """SB3's ``make_vec_env`` of env -> task info -> Monitor -> ``wrap`` (monitor files ``<rank>.monitor.csv``).

    The env and its task info (the kitchen's SubtaskInfo) are ``env_id``'s domain's (:meth:`DomainSpec.make_scored_env`).

    SB3 applies ``wrapper_class`` after its one Monitor, so the skill wrapper sits outside it and the
    Monitor records env-level episodes (env steps, subtasks); no second Monitor is added outside.
    """
    # Gymnasium's passive checker warns that FrankaKitchen's dict observations share objects between
    # steps, on every run; the flat view copies them, so the warning is noise here.
    kwargs = {"disable_env_checker": True, **env_kwargs}
    domain = env_domain(env_id)
    return sb3_make_vec_env(
        lambda: domain.make_scored_env(**kwargs), n_envs=n_envs, seed=seed,
        monitor_dir=None if monitor_dir is None else str(monitor_dir), wrapper_class=wrap, vec_env_cls=vec_env_cls,
        monitor_kwargs={"info_keywords": ("subtasks",), "override_existing": override_existing},
    )  # fmt: skip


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


def load_flat_prior(prior: str | os.PathLike | None, obs_dim: int, action_dim: int, algo: str | None = None) -> Any:
    """Load and check the action prior of a flat-prior method (``algo``; None: the first): it must exist and match the env's dims."""
    from sb3_helios.baselines import FlatActionPrior

    if prior is None:
        if algo is None:
            algo = next(name for name in method_names("flat") if prior_kind(name) == "flat")
        spec = PRIORS[str(get_method(algo).prior)]
        artifact = Path(spec.artifact)
        raise HeliosError(
            f"--algo {algo} needs --prior {artifact.stem.upper()}{artifact.suffix} (written by `helios-sb3 pretrain "
            f"--config {spec.config}`, e.g. runs/flat/{artifact})"
        )
    model = FlatActionPrior.load(prior)
    if (model.obs_dim, model.action_dim) != (obs_dim, action_dim):
        raise HeliosError(
            f"flat prior {str(prior)!r} has obs_dim={model.obs_dim}, action_dim={model.action_dim} but the env has "
            f"obs_dim={obs_dim}, action_dim={action_dim}; pretrain it on data of this env"
        )
    return model


def check_skill_model_dims(model: Any, obs_dim: int, action_dim: int, source: str) -> None:
    if (model.obs_dim, model.action_dim) != (obs_dim, action_dim):
        raise HeliosError(
            f"skill model {source!r} has obs_dim={model.obs_dim}, action_dim={model.action_dim} but the env has "
            f"obs_dim={obs_dim}, action_dim={action_dim}; pretrain a skill model on data of this env"
        )


def env_dims(env_kwargs: Mapping[str, Any], env_id: str | None = None) -> tuple[int, int]:
    """(obs_dim, action_dim) of ``env_id``'s flat env."""
    return env_domain(env_id).dims(env_kwargs)


#: The name of :func:`env_dims` before there were domains (the kitchen's dims by default).
kitchen_dims = env_dims
