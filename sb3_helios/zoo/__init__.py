"""rl_zoo3 plugin: a skill-level env per domain, the registry's zoo methods in ``ALGOS`` and their Optuna samplers.

Importing this module (``--gym-packages sb3_helios.zoo``, or ``python -m sb3_helios.zoo``)
registers:

- each domain's skill-level gymnasium id (:attr:`~sb3_helios.domains.DomainSpec.zoo_env_id`:
  :data:`SKILL_ENV_ID` ``HeliosKitchenSkill-v0``, ``HeliosPointMazeSkill-v0``): the domain's env
  (flat observations) in a :class:`~sb3_helios.envs.skill_wrapper.SkillActionWrapper` around the
  skill model given by ``env_kwargs["prior"]`` or the ``HELIOS_PRIOR`` environment variable;
- ``rl_zoo3.utils.ALGOS[name]`` for each method the registry marks
  :attr:`~sb3_helios.methods.MethodSpec.zoo` (:func:`zoo_algos`: helios and spirl):
  :class:`~sb3_helios.helios_sac.HeliosSAC` taking its skill model from the env's wrapper (spirl
  differs by its prior only);
- ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER`` entries for each.

rl_zoo3 counts agent steps: ``n_timesteps`` and ``learning_starts`` of
``zoo_configs/rl_zoo3/<algo>.yml`` are skills (L env steps each), unlike ``helios-sb3 train``'s
env steps. rl_zoo3's Monitor sits outside the skill wrapper, so its episode lengths are skills.
``rl_zoo3.train`` builds its ``--algo`` choices before it imports ``--gym-packages``, so the
new names are accepted only when this module is imported first: ``python -m sb3_helios.zoo
train ...`` does that, then runs rl_zoo3's own command.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_helios.common.errors import HeliosError
from sb3_helios.domains import DOMAINS, default_domain, get_domain
from sb3_helios.helios_sac import HeliosSAC
from sb3_helios.methods import METHODS
from sb3_helios.priors import shipped_names

#: The gymnasium id of the default domain's skill-level env (the kitchen's).
SKILL_ENV_ID = str(default_domain().zoo_env_id)
#: Environment variable naming the skill model (``skill_model.pt``) when ``env_kwargs`` has no ``prior``.
PRIOR_ENV_VAR = "HELIOS_PRIOR"


def zoo_algos() -> tuple[str, ...]:
    """The methods this plugin adds to rl_zoo3: those the registry marks :attr:`~sb3_helios.methods.MethodSpec.zoo`."""
    return tuple(name for name, spec in METHODS.items() if spec.zoo)


#: The methods this plugin added to rl_zoo3 when imported (:func:`zoo_algos` reads the registry now).
ZOO_ALGOS: tuple[str, ...] = zoo_algos()


def config_path(algo: str) -> Path:
    """The packaged rl_zoo3 hyperparameter file of ``algo`` (``-conf``), keyed by :data:`SKILL_ENV_ID`."""
    return Path(__file__).resolve().parents[1] / "zoo_configs" / "rl_zoo3" / f"{algo}.yml"


def skill_env_ids() -> dict[str, str]:
    """Each domain's skill-level env id -> the env id of the domain."""
    return {str(spec.zoo_env_id): spec.env_id for spec in DOMAINS.values() if spec.zoo_env_id}


def make_skill_env(prior: str | os.PathLike | None = None, episode_steps: int | None = None, latent_bound: float = 2.0,
                   latent_map: str = "atanh", base_env: str | None = None, **env_kwargs: Any) -> gym.Env:  # fmt: skip
    """The domain's env -> its task info -> SkillActionWrapper around the skill model ``prior`` (or ``$HELIOS_PRIOR``).

    :param episode_steps: env steps per episode (the env's TimeLimit; default: the domain's, the kitchen's 280).
        Not ``max_episode_steps``: ``gym.make`` takes that one itself and would cut episodes after as many *skills*.
    :param base_env: the domain's env id (each skill-level id registers its own; default: the kitchen).
    :param env_kwargs: more arguments of the domain's env (the kitchen's ``tasks``).
    """
    from sb3_helios.envs.skill_wrapper import SkillActionWrapper
    from sb3_helios.skills.skill_model import SkillModel

    domain = default_domain() if base_env is None else get_domain(base_env)
    prior = prior if prior is not None else os.environ.get(PRIOR_ENV_VAR)
    if not prior:
        raise HeliosError(f"{domain.zoo_env_id} needs a skill model: set {PRIOR_ENV_VAR}=runs/prior/skill_model.pt "
                          f"(or a shipped prior: {shipped_names()}) or pass --env-kwargs prior:\"'runs/prior/skill_model.pt'\"")  # fmt: skip
    kwargs = domain.env_kwargs(env_kwargs)
    if episode_steps is not None:
        kwargs["max_episode_steps"] = int(episode_steps)
    env = domain.make_scored_env(**{"disable_env_checker": True, **kwargs})
    return SkillActionWrapper(env, SkillModel.load(prior), latent_bound=latent_bound, latent_map=latent_map,
                              return_actions=False)  # fmt: skip


def sample_helios_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """Optuna sampler of HeliosSAC: target divergence, learning rates, tau, batch size, discount per env step."""
    params = {
        "target_divergence": trial.suggest_float("target_divergence", 1.0, 10.0),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        # The temperature's own step: how fast alpha tracks the divergence (the switch found when spirl's numbers were checked against the published ones).
        "temperature_lr": trial.suggest_float("temperature_lr", 1e-4, 1e-2, log=True),
        "tau": trial.suggest_float("tau", 1e-3, 0.05, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 9),
        # Per env step (a skill of k steps is discounted by gamma**k): 0.99 per 10-step skill is ~1e-3.
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 1e-2, log=True),
    }
    return convert_helios_params(params)


def convert_helios_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """A trial's sampled values as HeliosSAC arguments (``batch_size_pow`` -> ``batch_size``, ``one_minus_gamma`` -> ``gamma``)."""
    params = dict(sampled)
    if "batch_size_pow" in params:
        params["batch_size"] = 2 ** int(params.pop("batch_size_pow"))
    if "one_minus_gamma" in params:
        params["gamma"] = 1.0 - float(params.pop("one_minus_gamma"))
    return params


class ZooHeliosSAC(HeliosSAC):
    """:class:`~sb3_helios.helios_sac.HeliosSAC` whose ``skill_model`` defaults to the env's (rl_zoo3 passes only config values).

    Its zips are HeliosSAC zips: ``HeliosSAC.load`` reads them.
    """

    def _setup_model(self) -> None:
        if self._skill_model is None and "skill_model_spec" not in self.policy_kwargs and self.env is not None \
                and self.env.has_attr("skill_model"):  # fmt: skip
            self._skill_model = self.env.get_attr("skill_model")[0]
        super()._setup_model()


def register() -> None:
    """Register the env id and, when rl_zoo3 is installed, the algorithms and samplers (idempotent)."""
    for skill_id, env_id in skill_env_ids().items():
        if skill_id not in gym.registry:
            gym.register(id=skill_id, entry_point=make_skill_env, kwargs={"base_env": env_id})
    try:
        from rl_zoo3 import hyperparams_opt, utils
    except ImportError:  # the env id alone is useful without rl_zoo3 (gym.make)
        return
    for algo in zoo_algos():
        utils.ALGOS[algo] = ZooHeliosSAC
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = sample_helios_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo] = convert_helios_params


register()
