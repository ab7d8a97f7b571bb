"""The registry of Phase II methods (as rl_zoo3's ``ALGOS``): one frozen :class:`MethodSpec` per method.

``train``, ``evaluate`` and ``bench`` look a method up here instead of branching on its name; a
new baseline is one :func:`register_method` call plus one ``zoo_configs/<name>.yml`` (or a
``-conf`` file). The method a zip was trained as is saved in it (:data:`METHOD_ATTR`), so loading
reads it back instead of guessing it from the policy class (:func:`method_of_zip`; older zips
fall back to the guess).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sb3_helios.common.errors import HeliosError

if TYPE_CHECKING:  # the registry stays light: CLI parsers list its names without importing torch
    from stable_baselines3.common.base_class import BaseAlgorithm

#: Model attribute holding the method name; SB3 saves it in the zip's ``data`` and ``load`` restores it.
METHOD_ATTR = "helios_method"

#: The load family of every skill-space zip (a HeliosSAC acting through its own skill wrapper).
SKILL_LOAD_FAMILY = "helios"
#: What a zip of each load family is, for messages (``"... is a flat SAC model"``); a new load family adds its entry.
LOAD_FAMILIES: dict[str, str] = {
    SKILL_LOAD_FAMILY: "a HeliosSAC (skill-space)",
    "flat_prior": "a FlatPriorSAC (flat-prior)",
    "sac": "a flat SAC",
}
#: The prior whose packaged config ``pretrain`` uses without ``--config`` (its domain's entry in
#: :attr:`sb3_helios.domains.DomainSpec.prior_configs`).
DEFAULT_PRIOR = "helios"
#: ``build_model(env, policy, prior, dataset, verbose, **algo_kwargs)``: a new model of the method.
ModelBuilder = Callable[..., "BaseAlgorithm"]


@dataclass(frozen=True)
class PriorSpec:
    """A pretrained prior some methods need: the pretraining config that makes it and the artifact it writes.

    :param kind: ``"skill"`` (a :class:`~sb3_helios.skills.skill_model.SkillModel`, ``pretrain``)
        or ``"flat"`` (a :class:`~sb3_helios.baselines.FlatActionPrior`, ``pretrain --config flat_prior``).
    :param dpm: whether its methods use the skill model's DPM (helios); a prior without one is a single
        Gaussian (spirl), and a given artifact without a DPM is refused for a ``dpm`` prior.
    :param flag: ``bench``'s option for a given artifact is ``--prior-<flag>`` (empty: the name, ``_`` as ``-``).
    """

    name: str
    config: str
    artifact: str
    kind: str
    dpm: bool = False
    flag: str = ""


@dataclass(frozen=True)
class MethodSpec:
    """Everything the experiment manager, the evaluator and the benchmark need to know about one method.

    :param algo: ``"module:Class"`` of the algorithm (imported on use, so the registry imports no torch model code).
    :param family: ``"skill"`` (acts in a skill model's latent space through the skill wrapper) or ``"flat"``.
    :param load_family: the kind of zip it writes; methods of one load family load each other's zips
        (``"helios"``: HeliosSAC, ``"flat_prior"``: FlatPriorSAC, ``"sac"``: an SB3 SAC zip, BCSAC's too;
        :data:`LOAD_FAMILIES` says what each is).
    :param prior: the :class:`PriorSpec` name it trains with (None: none).
    :param needs_dataset: whether a fresh model needs ``--dataset`` (bc clones its actor from it).
    :param model_kwargs: constructor arguments that define the method (not config keys: ssp *is* entropy).
    :param extra_keys: config keys beyond the algorithm's constructor arguments (bc's cloning keys).
    :param build_model: makes a new model (:data:`ModelBuilder`); None: ``algo_class(policy, env, ...)``.
    :param paper_result: the paper's Franka Kitchen figure (subtasks of 4 at 1.5 M env steps).
    :param compare_to: the method the benchmark report tests this one against, budget by budget, with Welch
        intervals over seeds (helios against spirl: the paper's claim); None: none.
    :param zoo: whether the rl_zoo3 plugin (:mod:`sb3_helios.zoo`) adds it to rl_zoo3's ``ALGOS`` (a skill method:
        a HeliosSAC whose arguments, :attr:`model_kwargs` included, are those of ``zoo_configs/rl_zoo3/<name>.yml``).
    :param published_curve: its published learning curve on the paper's domain (env steps -> subtasks), which the
        benchmark report sets beside it there when another method is tested against it; empty: none.
    :param published_source: what :attr:`published_curve` is and where it comes from, as the report names it.
    """

    name: str
    algo: str
    family: str
    load_family: str
    prior: str | None = None
    needs_dataset: bool = False
    label: str = ""
    paper_result: str = "–"
    compare_to: str | None = None
    model_kwargs: Mapping[str, Any] = field(default_factory=dict)
    extra_keys: tuple[str, ...] = ()
    build_model: ModelBuilder | None = None
    zoo: bool = False
    published_curve: Mapping[int, float] = field(default_factory=dict)
    published_source: str = ""

    @property
    def is_skill(self) -> bool:
        """Whether the method acts through the skill wrapper (env-step budgets are divided by L)."""
        return self.family == "skill"

    def algo_class(self) -> type[BaseAlgorithm]:
        """The algorithm class (imported now)."""
        module, _, name = self.algo.partition(":")
        return getattr(importlib.import_module(module), name)

    def make_model(self, env: Any, policy: str, prior: Any = None, dataset: Any = None, verbose: int = 0,
                   **algo_kwargs: Any) -> BaseAlgorithm:  # fmt: skip
        """A new model of this method on ``env``, tagged with its name (:data:`METHOD_ATTR`)."""
        if self.build_model is not None:
            model = self.build_model(env, policy, prior, dataset, verbose, **dict(self.model_kwargs), **algo_kwargs)
        else:
            extra = {"skill_model": prior} if self.is_skill else {}
            model = self.algo_class()(policy, env, verbose=verbose, **extra, **dict(self.model_kwargs), **algo_kwargs)
        setattr(model, METHOD_ATTR, self.name)
        return model


def _build_flat_prior(env: Any, policy: str, prior: Any, dataset: Any, verbose: int, **kwargs: Any) -> BaseAlgorithm:
    """FlatPriorSAC regularised towards the loaded action prior."""
    from sb3_helios.baselines import make_flat_prior_model

    return make_flat_prior_model(env, prior, policy=policy, verbose=verbose, **kwargs)


def _build_bc(env: Any, policy: str, prior: Any, dataset: Any, verbose: int, **kwargs: Any) -> BaseAlgorithm:
    """BCSAC with its actor cloned from ``dataset`` first."""
    from sb3_helios.baselines import make_bc_model

    if verbose >= 1:
        print(f"Cloning the actor from {getattr(dataset, 'dataset_id', dataset)} ...")  # (Episodes read by plan_run)
    model = make_bc_model(env, dataset, policy=policy, verbose=verbose, **kwargs)
    if verbose >= 1:
        info = model.bc_info  # type: ignore[attr-defined]
        print(f"Cloned {info['n_steps']} (s, a) pairs, {info['epochs']} epochs: "
              f"loss {info['loss_history'][0]:.3f} -> {info['loss_history'][-1]:.3f}")  # fmt: skip
    return model


PRIORS: dict[str, PriorSpec] = {}
METHODS: dict[str, MethodSpec] = {}
_BC_KEYS = ("bc_epochs", "bc_batch_size", "bc_learning_rate", "bc_loss", "obs_key")  # == baselines.bc.BC_KEYS (test)


def register_prior(spec: PriorSpec) -> PriorSpec:
    """Add (or replace) a prior."""
    if spec.kind not in ("skill", "flat"):
        raise HeliosError(f"prior {spec.name!r}: kind must be 'skill' or 'flat'; got {spec.kind!r}")
    PRIORS[spec.name] = spec
    return spec


def register_method(spec: MethodSpec) -> MethodSpec:
    """Add (or replace) a method; its hyperparameters come from ``zoo_configs/<name>.yml`` or ``-conf``."""
    if spec.family not in ("skill", "flat"):
        raise HeliosError(f"method {spec.name!r}: family must be 'skill' or 'flat'; got {spec.family!r}")
    if spec.prior is not None and spec.prior not in PRIORS:
        raise HeliosError(f"method {spec.name!r} needs prior {spec.prior!r}, which is not registered")
    if spec.is_skill and (spec.prior is None or PRIORS[spec.prior].kind != "skill"):
        raise HeliosError(f"skill method {spec.name!r} needs a skill prior")
    if spec.zoo and not spec.is_skill:
        raise HeliosError(f"method {spec.name!r}: only a skill method can be an rl_zoo3 algorithm (zoo=True)")
    METHODS[spec.name] = spec
    return spec


def unregister_method(name: str) -> None:
    """Remove a method (tests register toy methods)."""
    METHODS.pop(name, None)


def get_method(name: str) -> MethodSpec:
    """The spec of ``name``; a one-line HeliosError for an unknown one."""
    try:
        return METHODS[name]
    except KeyError:
        raise HeliosError(f"unknown algo {name!r}; choose one of: {', '.join(METHODS)}") from None


def method_names(family: str | None = None) -> tuple[str, ...]:
    """Registered method names (of one family, if given), in registration order."""
    return tuple(n for n, s in METHODS.items() if family is None or s.family == family)


def prior_kind(method: str) -> str | None:
    """``"skill"``, ``"flat"`` or None: the kind of prior ``method`` trains with."""
    spec = get_method(method)
    return None if spec.prior is None else PRIORS[spec.prior].kind


def method_of_data(data: Mapping[str, Any]) -> str | None:
    """The registered method a zip's ``data`` record names (None for a zip saved before the name was stored)."""
    name = data.get(METHOD_ATTR)
    return name if isinstance(name, str) and name in METHODS else None


register_prior(PriorSpec("helios", config="kitchen", artifact="skill_model.pt", kind="skill", dpm=True))
register_prior(PriorSpec("spirl", config="spirl", artifact="skill_model.pt", kind="skill"))
register_prior(PriorSpec("flat_prior", config="flat_prior", artifact="flat_prior.pt", kind="flat", flag="flat"))

_HELIOS = "sb3_helios.helios_sac:HeliosSAC"
# Published closed-loop SPIRL ("SPiRLv2", clvrai/spirl README, read off docs/resources/kitchen_results_cl.png).
_SPIRL_CL = {200_000: 2.5, 320_000: 2.6, 1_000_000: 2.9, 1_300_000: 2.95}
_SPIRL_CL_SOURCE = "closed-loop SPIRL curve (clvrai/spirl, kitchen-mixed, 280-step episodes)"
register_method(MethodSpec("helios", _HELIOS, "skill", "helios", prior="helios", label="HELIOS", paper_result="> 3.7",
                           compare_to="spirl", model_kwargs={"regularization": "prior"}, zoo=True))  # fmt: skip
register_method(MethodSpec("spirl", _HELIOS, "skill", "helios", prior="spirl", label="SPIRL (closed loop)",
                           paper_result="below HELIOS", model_kwargs={"regularization": "prior"}, zoo=True,
                           published_curve=_SPIRL_CL, published_source=_SPIRL_CL_SOURCE))  # fmt: skip
# SSP runs in the skill space of the SPIRL model (no DPM) without using its prior network.
register_method(MethodSpec("ssp", _HELIOS, "skill", "helios", prior="spirl", label="SSP (skill space, no prior)",
                           paper_result="< 0.5", model_kwargs={"regularization": "entropy"}))  # fmt: skip
register_method(MethodSpec("flat_prior", "sb3_helios.baselines:FlatPriorSAC", "flat", "flat_prior", prior="flat_prior",
                           label="SAC + flat prior", paper_result="not reported", build_model=_build_flat_prior))  # fmt: skip
register_method(MethodSpec("bc", "sb3_helios.baselines:BCSAC", "flat", "sac", needs_dataset=True, label="BC + SAC",
                           paper_result="< 0.5", extra_keys=_BC_KEYS, build_model=_build_bc))  # fmt: skip
register_method(MethodSpec("sac", "stable_baselines3:SAC", "flat", "sac", label="SAC", paper_result="< 0.5"))
