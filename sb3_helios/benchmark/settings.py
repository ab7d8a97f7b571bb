"""The benchmark's inputs: its defaults, the ``-params`` / ``--pretrain-params`` parsers, and every check made before work starts.

:func:`check_inputs` turns the arguments of :func:`~sb3_helios.benchmark.runner.run_learning_benchmark`
into one frozen :class:`BenchConfig` (or a one-line :class:`~sb3_helios.common.errors.HeliosError`),
writing nothing; :func:`check_settings` then holds a bench folder to the settings its results
were made with (``bench.yml``). What depends on the env (its kwargs and tasks, the play data, the
pretraining config of each prior, the dims a given prior must have) is its domain's
(:mod:`sb3_helios.domains`); what depends on a method (its prior, whether it reads the dataset) is
its registry entry (:mod:`sb3_helios.methods`), read when the bench runs.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from sb3_helios.benchmark.final import DEFAULT_FINAL_EPISODES
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_write_text, from_record, to_record, yaml_safe
from sb3_helios.common.validate import (
    check_datasets,
    check_device,
    check_frequency,
    check_num_threads,
    check_output_dir,
    check_seed,
    check_verbose,
    is_whole,
)
from sb3_helios.data.minari_data import dataset_record
from sb3_helios.domains import DomainSpec, default_domain, get_domain
from sb3_helios.envs.kitchen import KITCHEN_ENV_ID
from sb3_helios.methods import METHODS as METHOD_SPECS
from sb3_helios.methods import PRIORS as PRIOR_SPECS
from sb3_helios.methods import method_names
from sb3_helios.priors import prior_record, resolve_prior, shipped_names
from sb3_helios.train import (
    check_hyperparam_values,
    check_refill,
    default_env_kwargs,
    int_like,
    load_hyperparams,
    parse_value,
    read_yaml,
    valid_hyperparam_keys,
)

# The methods and priors are the registry's (:mod:`sb3_helios.methods`), read when the bench runs: a
# method registered after this import is benchmarked like the others.
#: Pretraining config sections (``--pretrain-params`` keys start with one, or with a prior name).
PRETRAIN_SECTIONS: tuple[str, ...] = ("data", "net", "optim", "loss", "dpm", "plots")
#: The paper's budget and episode length (the paper, SPIRL and FrankaKitchen-v1), for the report of its domain.
PAPER_BUDGET = 1_500_000
PAPER_EPISODE_STEPS = 280
#: Bench folders are run state (replay buffers, checkpoints): outside git, as train's logs/ are.
DEFAULT_OUT = Path("runs") / "bench"
DEFAULT_BUDGET = PAPER_BUDGET
DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
DEFAULT_WORKERS = 2
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_CHECKPOINT_FREQ = 100_000
DEFAULT_BACKEND = "local"
SETTINGS_NAME = "bench.yml"
#: A run's evaluation curve, in its folder ``runs/<method>/seed_<k>/`` (:mod:`~sb3_helios.benchmark.evaluations`).
RUN_CSV = "evaluations.csv"
#: The env of a ``bench.yml`` that records none: every bench before env ids were recorded ran on the kitchen.
UNRECORDED_ENV_ID = KITCHEN_ENV_ID
#: Settings the recorded results depend on: a second invocation must repeat them.
_FIXED_SETTINGS = ("env_id", "dataset", "tasks", "eval_tasks", "env_kwargs", "eval_freq", "eval_episodes", "hyperparams",
                   "pretrain_epochs", "pretrain_overrides", "priors", "overlap")  # fmt: skip
#: The ``bench.yml`` settings that hold paths (a dataset directory, the given priors): recorded relative to the bench
#: folder (:func:`~sb3_helios.common.io.record_path`), so that a bench folder copied beside its priors still resolves.
PATH_SETTINGS = ("dataset", "priors")


# --------------------------------------------------------------------------- the registry, read now
def default_methods() -> list[str]:
    """The methods of a bench without ``--methods``: every registered one, in registration order."""
    return list(method_names())


def prior_of(method: str) -> str | None:
    """The prior ``method`` trains with (None: none, or a method the registry does not hold)."""
    spec = METHOD_SPECS.get(method)
    return None if spec is None else spec.prior


class _PriorOf(Mapping[str, "str | None"]):
    """``{method: the prior it trains with}``, looked up in the registry on every access (not a copy)."""

    def __getitem__(self, method: str) -> str | None:
        if method not in METHOD_SPECS:
            raise KeyError(method)
        return METHOD_SPECS[method].prior

    def __iter__(self) -> Iterator[str]:
        return iter(list(METHOD_SPECS))

    def __len__(self) -> int:
        return len(METHOD_SPECS)


#: The prior each method trains with (None: none), read from the method registry on each access.
PRIOR_OF: Mapping[str, str | None] = _PriorOf()


def prior_order(names: Iterable[str]) -> list[str]:
    """``names`` in the registry's order of priors (others after them)."""
    order = {name: i for i, name in enumerate(PRIOR_SPECS)}
    return sorted(set(names), key=lambda name: (order.get(name, len(order)), name))


def prior_artifact(name: str) -> str:
    """The file pretraining ``name`` writes (``skill_model.pt``, ``flat_prior.pt``)."""
    return PRIOR_SPECS[name].artifact


def prior_flag(name: str) -> str:
    """The bench option giving the ``name`` prior instead of pretraining it (``--prior-helios``, ``--prior-flat``)."""
    spec = PRIOR_SPECS.get(name)
    return f"--prior-{(spec.flag if spec is not None else '') or name.replace('_', '-')}"


def bench_domain(env_id: str | None = None) -> DomainSpec:
    """The domain of ``env_id`` (None: the default domain's); a one-line HeliosError for an unknown id."""
    return default_domain() if env_id is None else get_domain(env_id)


def recorded_env_id(saved: Mapping[str, Any]) -> str | None:
    """The env a folder's ``bench.yml`` was made on (:data:`UNRECORDED_ENV_ID` if it records none; None without one)."""
    if not saved:
        return None
    return str(saved.get("env_id") or UNRECORDED_ENV_ID)


# --------------------------------------------------------------------------- parsing
def parse_method_params(items: Sequence[str] | None, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``-params`` of the benchmark: ``KEY:VALUE`` for every method, ``METHOD.KEY:VALUE`` for one; checked per method."""
    per_method: dict[str, dict[str, Any]] = {m: {} for m in methods if m in METHOD_SPECS}  # others: refused later
    shared: dict[str, Any] = {}
    scoped: list[tuple[str, str, Any]] = []
    for item in items or ():
        key, sep, value = str(item).partition(":")
        if not sep or not key:
            raise HeliosError(
                f"-params expects [METHOD.]KEY:VALUE pairs (e.g. batch_size:64 or bc.bc_epochs:10); got {item!r}"
            )
        method, dot, name = key.strip().rpartition(".")
        if dot and method not in METHOD_SPECS:
            raise HeliosError(f"-params {key}: unknown method {method!r}; choose one of: {', '.join(method_names())}")
        if dot:
            scoped.append((method, name, parse_value(value.strip())))
        else:
            shared[name] = parse_value(value.strip())
    for values in per_method.values():
        values.update(shared)
    for method, name, value in scoped:  # a method's own value wins over a shared one
        if method in per_method:
            per_method[method][name] = value
    for method, values in per_method.items():
        valid = set(valid_hyperparam_keys(method)) - {"n_timesteps"}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise HeliosError(
                f"-params {unknown} not valid for {method} (the budget is -n); prefix a key meant for one method "
                f"with its name (e.g. bc.bc_epochs:10); valid keys of {method}: {', '.join(sorted(valid))}"
            )
    return per_method


def parse_pretrain_params(items: Sequence[str] | None) -> dict[str, Any]:
    """``--pretrain-params`` ``SECTION.KEY:VALUE`` (every prior) or ``PRIOR.SECTION.KEY:VALUE`` (one) as nested dicts."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = str(item).partition(":")
        parts = key.strip().split(".")
        ok = sep and (
            (len(parts) == 2 and parts[0] in PRETRAIN_SECTIONS)
            or (len(parts) == 3 and parts[0] in PRIOR_SPECS and parts[1] in PRETRAIN_SECTIONS)
        )
        if not ok:
            raise HeliosError(
                f"--pretrain-params expects [PRIOR.]SECTION.KEY:VALUE (sections {', '.join(PRETRAIN_SECTIONS)}; priors "
                f"{', '.join(PRIOR_SPECS)}), e.g. optim.batch_size:64 or helios.dpm.gamma0:2; got {item!r}"
            )
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = parse_value(value.strip())
    return out


def prior_overrides(pretrain_overrides: Mapping[str, Any] | None, prior: str) -> dict[str, Any]:
    """The config sections for ``prior``: the shared sections, then its own (``{prior: {...}}``) on top."""
    shared = {k: dict(v) for k, v in (pretrain_overrides or {}).items() if k in PRETRAIN_SECTIONS}
    for section, values in dict((pretrain_overrides or {}).get(prior) or {}).items():
        shared.setdefault(section, {}).update(values)
    return shared


# --------------------------------------------------------------------------- the checked inputs
def default_env_id() -> str:
    """The env of a bench without ``--env``: the default domain's (read now)."""
    return default_domain().env_id


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark's inputs, checked and resolved by :func:`check_inputs`: one object for the scheduler and ``bench.yml``.

    Its defaults are the benchmark's (``helios-sb3 bench`` shows them: :func:`bench_defaults`).

    :param env_id: the env every run trains and is evaluated on (its :mod:`~sb3_helios.domains` domain).
    :param methods: the methods to run (default: every registered one, read at call time).
    :param dataset: the play data of the pretraining and bc (None: the domain's ``dataset_id``).
    :param given: ``{prior: artifact}`` given instead of pretrained (resolved paths).
    :param needed: the priors the methods train with, in the registry's order.
    :param per_method: ``{method: {key: value}}`` overrides of each method's zoo config.
    :param train_kwargs: the training env's kwargs (tasks included); ``eval_kwargs`` the evaluation one's.
    :param env_kwargs: the kwargs ``bench.yml`` records (``train_kwargs`` without the task list).
    :param tasks: the tasks training counts; ``eval_tasks`` those evaluation counts (``("success",)`` without a task list).
    :param backend: where the runs execute (:data:`sb3_helios.backends.BACKENDS`).
    :param final_episodes: held-out episodes per mode of each finished run's final evaluation
        (:mod:`~sb3_helios.benchmark.final`; 0: none). Not in ``bench.yml``: it changes no run.
    """

    out: Path = DEFAULT_OUT
    env_id: str = field(default_factory=default_env_id)
    methods: list[str] = field(default_factory=default_methods)
    seeds: Sequence[int] = DEFAULT_SEEDS
    n_timesteps: int = DEFAULT_BUDGET
    dataset: str | list[str] | None = None
    pretrain_epochs: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    given: dict[str, str] = field(default_factory=dict)
    needed: list[str] = field(default_factory=list)
    per_method: dict[str, dict[str, Any]] = field(default_factory=dict)
    train_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_kwargs: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    tasks: list[str] = field(default_factory=list)
    eval_tasks: list[str] = field(default_factory=list)
    eval_freq: int = DEFAULT_EVAL_FREQ
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    workers: int = DEFAULT_WORKERS
    checkpoint_freq: int = DEFAULT_CHECKPOINT_FREQ
    save_replay_buffer: bool = True
    keep_replay_buffers: bool = False
    keep_checkpoints: bool = False
    device: str = "auto"
    num_threads: int = 1
    refill: str = "policy"
    verbose: int = 1
    overlap: bool = False
    backend: str = DEFAULT_BACKEND
    final_episodes: int = DEFAULT_FINAL_EPISODES

    def settings(self) -> dict[str, Any]:
        """What ``bench.yml`` records (:func:`check_settings` compares the :data:`_FIXED_SETTINGS` among them)."""
        return {
            "env_id": self.env_id, "dataset": self.dataset, "tasks": self.tasks, "eval_tasks": self.eval_tasks,
            "env_kwargs": self.env_kwargs, "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes, "hyperparams": yaml_safe(self.per_method),
            "pretrain_epochs": self.pretrain_epochs, "pretrain_overrides": self.overrides, "priors": self.given,
            "n_timesteps": self.n_timesteps, "methods": self.methods, "seeds": self.seeds,
            # Recorded only when on, so the bench.yml of every earlier (exact-mode) benchmark still matches.
            **({"overlap": True} if self.overlap else {}),
        }  # fmt: skip


def bench_defaults() -> dict[str, Any]:
    """``{field: default}`` of :class:`BenchConfig`, factories called now (the registry's methods, the default env)."""
    return {f.name: f.default_factory() if f.default is MISSING else f.default for f in fields(BenchConfig)}  # type: ignore[misc]


def check_inputs(
    *,
    out_dir: str | os.PathLike,
    methods: Sequence[str] | None,
    seeds: Sequence[int],
    n_timesteps: int,
    dataset: str | os.PathLike | Sequence[str | os.PathLike] | None,
    workers: int,
    pretrain_epochs: int | None,
    pretrain_overrides: Mapping[str, Any] | None,
    priors: Mapping[str, str | os.PathLike] | None,
    eval_freq: int,
    eval_episodes: int,
    tasks: Sequence[str] | None,
    eval_tasks: Sequence[str] | None,
    env_kwargs: Mapping[str, Any] | None,
    hyperparams: Mapping[str, Mapping[str, Any]] | None,
    checkpoint_freq: int,
    save_replay_buffer: bool,
    keep_replay_buffers: bool,
    keep_checkpoints: bool,
    device: str,
    num_threads: int,
    report_only: bool,
    refill: str,
    verbose: int,
    overlap: bool = False,
    env_id: str | None = None,
    backend: str = DEFAULT_BACKEND,
    final_episodes: int = DEFAULT_FINAL_EPISODES,
) -> BenchConfig:
    """Check every input of a benchmark call and resolve it; writes nothing, so a refused call leaves nothing a
    later call would have to repeat. The arguments (and their defaults) are those of
    :func:`~sb3_helios.benchmark.runner.run_learning_benchmark`, which documents them; with ``report_only``
    the output folder, the pretraining configs and the dataset are not checked (nothing is trained).
    """
    out = Path(out_dir)
    domain = bench_domain(env_id)
    if not is_whole(final_episodes) or final_episodes < 0:
        raise HeliosError(
            f"--final-episodes must be a whole number >= 0 (0: no held-out final evaluation); got {final_episodes!r}"
        )
    methods = list(dict.fromkeys(default_methods() if methods is None else methods))
    seeds = [int(s) for s in dict.fromkeys(seeds)]
    n_timesteps = _check_grid(methods, seeds, n_timesteps, workers, eval_freq, eval_episodes, refill, pretrain_epochs)
    given = _given_priors(priors)
    # The shared validation path (sb3_helios.common.validate): every input, before bench.yml or any folder is written.
    if not report_only:
        check_output_dir(out, "--out")
    device = check_device(device)
    checkpoint_freq = check_frequency(checkpoint_freq, "--checkpoint-freq")
    num_threads, verbose = check_num_threads(num_threads), check_verbose(verbose)
    train_kwargs, eval_kwargs = _env_kwargs(domain, tasks, eval_tasks, env_kwargs)
    # One env made, reset and stepped: an env or kwargs no run could use fail here, and its dims check the given priors.
    dims = domain.dims(train_kwargs) if given or not report_only else None
    for name, path in given.items():
        check_given_prior(name, path, domain.env_id, dims)
    per_method = {m: _checked_hyperparams(m, (hyperparams or {}).get(m), domain.env_id) for m in methods}
    overrides = yaml_safe(dict(pretrain_overrides or {}))
    needed = prior_order({prior_of(m) for m in methods} - {None})  # type: ignore[arg-type]
    dataset = domain.dataset_id if dataset is None else dataset
    if not report_only:
        _check_pretrain_configs(domain, [name for name in needed if name not in given], overrides)
        if _needs_dataset(out, methods, needed, given):
            if dataset is None:
                raise HeliosError(f"{domain.env_id} has no default play data to pretrain on or clone from; "
                                  "pass --dataset MINARI_ID_OR_DIR")  # fmt: skip
            check_datasets(dataset, collected=collected_datasets(domain))  # the default is collected when missing
    return BenchConfig(
        out=out, env_id=domain.env_id, methods=methods, seeds=seeds, n_timesteps=n_timesteps,
        dataset=None if dataset is None else dataset_record(dataset), pretrain_epochs=pretrain_epochs,
        overrides=overrides, given=given, needed=needed, per_method=per_method, train_kwargs=train_kwargs,
        eval_kwargs=eval_kwargs, env_kwargs={k: v for k, v in train_kwargs.items() if k != domain.task_key},
        tasks=list(domain.task_names(train_kwargs)), eval_tasks=list(domain.task_names(eval_kwargs)),
        eval_freq=int(eval_freq), eval_episodes=int(eval_episodes), workers=int(workers),
        checkpoint_freq=int(checkpoint_freq), save_replay_buffer=bool(save_replay_buffer),
        keep_replay_buffers=bool(keep_replay_buffers), keep_checkpoints=bool(keep_checkpoints), device=device,
        num_threads=int(num_threads), refill=refill, verbose=int(verbose), overlap=bool(overlap), backend=str(backend),
        final_episodes=int(final_episodes),
    )  # fmt: skip


def _env_kwargs(domain: DomainSpec, tasks: Sequence[str] | None, eval_tasks: Sequence[str] | None,
                env_kwargs: Mapping[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:  # fmt: skip
    """The training and the evaluation env's kwargs: the domain's defaults, ``env_kwargs``, then the task lists."""
    if domain.task_key is None:
        for flag, value in (("--tasks", tasks), ("--eval-tasks", eval_tasks)):
            if value:
                raise HeliosError(f"{flag} is for envs with a task list; {domain.env_id} has none (drop {flag})")
    train_kwargs = default_env_kwargs(tasks, env_kwargs, domain.env_id)
    same_tasks = None if domain.task_key is None else train_kwargs[domain.task_key]
    return train_kwargs, default_env_kwargs(eval_tasks or same_tasks, env_kwargs, domain.env_id)


def recorded_eval_kwargs(saved: Mapping[str, Any]) -> dict[str, Any]:
    """The evaluation env's kwargs of a folder's recorded settings (``bench.yml``), as the bench that wrote it built them."""
    domain = bench_domain(recorded_env_id(saved))
    tasks = saved.get("tasks") if domain.task_key is not None else None  # a task-less domain records ['success']
    eval_tasks = saved.get("eval_tasks") if domain.task_key is not None else None
    return _env_kwargs(domain, tasks, eval_tasks, saved.get("env_kwargs"))[1]


def collected_datasets(domain: DomainSpec) -> tuple[str, ...]:
    """The dataset ids the bench collects when missing: the domain's default play data, if it has a collector."""
    return (domain.dataset_id,) if domain.dataset_id is not None and domain.collector is not None else ()


def _check_grid(methods: list[str], seeds: list[int], n_timesteps: int, workers: int, eval_freq: int, eval_episodes: int,
                refill: str, pretrain_epochs: int | None) -> int:  # fmt: skip
    """Methods, seeds, the counts and the refill; returns the budget as an int."""
    unknown = [m for m in methods if m not in METHOD_SPECS]
    if unknown or not methods:
        raise HeliosError(f"unknown method(s) {unknown}; choose from: {', '.join(method_names())}")
    if not seeds or min(seeds) < 0:
        raise HeliosError(f"--seeds must be one or more integers >= 0; got {seeds}")
    for seed in seeds:
        check_seed(seed, "--seeds")  # (below 2**32, numpy's limit)
    n_timesteps = int_like(n_timesteps, "-n")
    for name, value, low in (("-n", n_timesteps, 1), ("--workers", workers, 1), ("--eval-freq", eval_freq, 1),
                             ("--eval-episodes", eval_episodes, 1)):  # fmt: skip
        if int(value) < low:
            raise HeliosError(f"{name} must be >= {low}; got {value}")
    check_refill(refill)
    if pretrain_epochs is not None and int(pretrain_epochs) < 1:
        raise HeliosError(f"--pretrain-epochs must be >= 1; got {pretrain_epochs}")
    return n_timesteps


def check_bench_folder(out: Path) -> None:
    """Refuse to report on a folder no bench wrote (``--report-only`` there once wrote an empty kitchen report)."""
    if not any((out / name).exists() for name in (SETTINGS_NAME, "runs", "evaluations.csv")):
        raise HeliosError(f"{str(out)!r} holds no benchmark (no {SETTINGS_NAME}, runs/ or evaluations.csv); --report-only "
                          "rebuilds the report of a folder a bench wrote: pass that --out")  # fmt: skip


def _needs_dataset(out: Path, methods: Sequence[str], needed: Sequence[str], given: Mapping[str, str]) -> bool:
    """Whether this call reads the dataset: a method clones from it (bc) or a prior is still to pretrain on it."""
    to_pretrain = [name for name in needed
                   if name not in given and not (out / "priors" / name / prior_artifact(name)).is_file()]  # fmt: skip
    return bool(to_pretrain) or any(METHOD_SPECS[m].needs_dataset for m in methods)


def _given_priors(priors: Mapping[str, str | os.PathLike] | None) -> dict[str, str]:
    """``{prior: recorded path or shipped name}`` of the artifacts given; each must name a prior and exist."""
    given = {k: prior_record(v) for k, v in (priors or {}).items() if v is not None}
    for name, path in given.items():
        if name not in PRIOR_SPECS:
            raise HeliosError(f"unknown prior {name!r}; priors are: {', '.join(PRIOR_SPECS)}")
        if not resolve_prior(path).is_file():
            raise HeliosError(f"the given {name} prior {path!r} does not exist (shipped priors: {shipped_names()})")
    return given


def _checked_hyperparams(method: str, values: Mapping[str, Any] | None, env_id: str | None = None) -> dict[str, Any]:
    """``method``'s overrides: valid keys (the budget is -n), and values valid over its zoo config for ``env_id``."""
    values = dict(values or {})
    bad = sorted(set(values) - (set(valid_hyperparam_keys(method)) - {"n_timesteps"}))
    if bad:
        raise HeliosError(f"hyperparameter(s) {bad} are not valid for {method}")
    try:
        check_hyperparam_values({**load_hyperparams(method, bench_domain(env_id).env_id), **values})
    except HeliosError as exc:
        raise HeliosError(f"{method}: {exc}") from None
    return values


def _check_pretrain_configs(domain: DomainSpec, priors: Sequence[str], overrides: Mapping[str, Any]) -> None:
    """The domain's pretraining config of each prior to pretrain here: refused now, not in a worker."""
    from sb3_helios.skills.pretrain import load_config

    for name in priors:
        config = domain.prior_config(name)  # (no packaged config: its own error, which says what to do)
        try:
            load_config(config, prior_overrides(overrides, name))
        except HeliosError as exc:
            source = "--pretrain-params or " if prior_overrides(overrides, name) else ""
            raise HeliosError(f"the {name} prior's pretrain config ({source}{config}): {exc}") from None


def check_given_prior(name: str, path: str, env_id: str | None = None, dims: tuple[int, int] | None = None) -> None:
    """Refuse a given prior artifact (``--prior-<name>``) of the wrong kind, damaged, or not of the env, with one line.

    A skill prior needs a skill model (with its DPM for a :attr:`~sb3_helios.methods.PriorSpec.dpm` prior,
    helios; spirl does not use one), a flat prior a flat action prior; each must fit ``env_id``'s env
    (``dims``: its (obs_dim, action_dim), made from its domain when not given).
    """
    flag, spec = prior_flag(name), PRIOR_SPECS[name]
    domain = bench_domain(env_id)
    try:
        if spec.kind == "flat":
            from sb3_helios.baselines import FlatActionPrior

            artifact = FlatActionPrior.load(path)
        else:
            from sb3_helios.skills.skill_model import SkillModel

            artifact = SkillModel.load(path)
    except HeliosError as exc:
        raise HeliosError(f"{flag}: {exc}") from None
    want = domain.dims() if dims is None else tuple(dims)
    got = (int(artifact.obs_dim), int(artifact.action_dim))
    if got != want:
        raise HeliosError(f"{flag} {path!r} has obs_dim={got[0]}, action_dim={got[1]}; {domain.env_id} needs "
                          f"{want[0]} and {want[1]} (pass a prior pretrained on its data)")  # fmt: skip
    if spec.dpm and getattr(artifact, "dpm", None) is None:
        single = next((p.name for p in PRIOR_SPECS.values() if p.kind == "skill" and not p.dpm), None)
        what, instead = (f" (a {single.upper()} prior)", f"pass it as {prior_flag(single)}, or ") if single else ("", "pass ")
        config = domain.prior_configs.get(name)
        raise HeliosError(f"{flag} {path!r} is a skill model without a DPM{what}; {instead}a prior pretrained with "
                          + (f"the {config} config" if config else "a DPM"))  # fmt: skip


# --------------------------------------------------------------------------- the folder's settings
def read_settings(out: Path) -> dict[str, Any]:
    """The bench folder's recorded settings (``bench.yml``; {} without one), its paths absolute.

    A relative path is the bench folder's (:func:`write_settings`), or, where it names nothing there, the folder's
    the record was written in (a bench moved without its prior); an absolute one (a ``bench.yml`` written before
    paths were recorded relative) is read as it is.
    """
    path = Path(out) / SETTINGS_NAME
    saved = read_yaml(path, "benchmark settings") if path.is_file() else {}
    if not isinstance(saved, dict):
        return {}
    return from_record(saved, PATH_SETTINGS, out)


def write_settings(out: Path, settings: Mapping[str, Any], *, record_folder: bool = True) -> None:
    """Write ``settings`` as the bench folder's ``bench.yml``, its paths relative to the folder (:func:`read_settings`).

    ``record_folder``: also record the folder's absolute path (``written_in``), where a moved bench finds what it
    names; a published copy (``bench/portable_records.py``) leaves it out.
    """
    record = to_record(settings, PATH_SETTINGS, out, record_folder=record_folder)
    atomic_write_text(yaml.safe_dump(yaml_safe(record), sort_keys=False), Path(out) / SETTINGS_NAME)


def has_results(out: Path) -> bool:
    """Whether the bench folder holds anything made with its recorded settings: a run or a (partial) prior."""
    runs = out / "runs"
    # runs/<method>/seed_<k>/<method>/<env id>_<N>/<env id>/args.yml: a run of any env
    if runs.is_dir() and (any(runs.glob(f"*/seed_*/{RUN_CSV}")) or any(runs.glob("*/seed_*/*/*_*/*/args.yml"))):
        return True
    priors = out / "priors"
    artifacts = {"checkpoint.pt", *(spec.artifact for spec in PRIOR_SPECS.values())}
    return priors.is_dir() and any(any(priors.glob(f"*/{name}")) for name in sorted(artifacts))


def check_settings(out: Path, settings: dict[str, Any]) -> None:
    """Refuse settings that differ from those of the results already in ``out``; then record them.

    The run list and the budget may change; hyperparameters are compared for the methods both
    invocations run (a method added later brings its own). A ``bench.yml`` that records no env id
    was made on the kitchen (:data:`UNRECORDED_ENV_ID`).
    """
    path = out / SETTINGS_NAME
    record = dict(settings)
    # Settings of a call that made nothing (it failed before any run or prior started) bind no one.
    if path.is_file() and has_results(out):
        old = read_settings(out)
        if old.get("dataset") is not None:  # as a record, so that a literal ~ written by older code still matches
            old["dataset"] = dataset_record(old["dataset"])
        old["env_id"] = old.get("env_id") or UNRECORDED_ENV_ID
        settings = {**settings, "env_id": settings.get("env_id") or UNRECORDED_ENV_ID}
        changed = [k for k in _FIXED_SETTINGS if k != "hyperparams" and old.get(k) != settings.get(k)]
        old_hp, new_hp = dict(old.get("hyperparams") or {}), dict(settings.get("hyperparams") or {})
        changed += [f"hyperparams of {m}" for m in new_hp if m in old_hp and old_hp[m] != new_hp[m]]
        if changed:
            diff = "; ".join(
                f"{k}: {old.get(k)!r} -> {settings.get(k)!r}" if not k.startswith("hyperparams of ")
                else f"{k}: {old_hp[k[15:]]!r} -> {new_hp[k[15:]]!r}" for k in changed
            )  # fmt: skip
            raise HeliosError(
                f"bench folder {str(out)!r} holds results made with other settings ({diff}); repeat them, or pass another --out"
            )
        record["hyperparams"] = {**old_hp, **new_hp}
        record["methods"] = list(dict.fromkeys([*(old.get("methods") or []), *settings["methods"]]))
        record["seeds"] = sorted({*(old.get("seeds") or []), *settings["seeds"]})
    write_settings(out, record)
