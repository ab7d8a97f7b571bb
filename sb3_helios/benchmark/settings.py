"""The benchmark's inputs: its defaults, the ``-params`` / ``--pretrain-params`` parsers, and every check made before work starts.

:func:`check_inputs` turns the arguments of :func:`~sb3_helios.benchmark.runner.run_learning_benchmark`
into one frozen :class:`BenchConfig` (or a one-line :class:`~sb3_helios.common.errors.HeliosError`),
writing nothing; :func:`check_settings` then holds a bench folder to the settings its results
were made with (``bench.yml``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_write_text, yaml_safe
from sb3_helios.common.validate import (
    check_datasets,
    check_device,
    check_env_kwargs,
    check_frequency,
    check_num_threads,
    check_output_dir,
    check_verbose,
)
from sb3_helios.data.collect import DEFAULT_DATASET_ID
from sb3_helios.data.minari_data import dataset_record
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

# The methods and priors, from the registry (:mod:`sb3_helios.methods`). SSP runs in the skill
# space of the SPIRL model (single-Gaussian prior, no DPM) without using its prior network.
METHODS: tuple[str, ...] = method_names()
#: The prior each method trains with (None: none).
PRIOR_OF: dict[str, str | None] = {name: spec.prior for name, spec in METHOD_SPECS.items()}
PRIORS: tuple[str, ...] = tuple(PRIOR_SPECS)
#: The packaged pretraining config of each prior and the artifact it writes.
PRIOR_CONFIGS: dict[str, str] = {name: spec.config for name, spec in PRIOR_SPECS.items()}
PRIOR_FILES: dict[str, str] = {name: spec.artifact for name, spec in PRIOR_SPECS.items()}
#: Pretraining config sections (``--pretrain-params`` keys start with one, or with a prior name).
PRETRAIN_SECTIONS: tuple[str, ...] = ("data", "net", "optim", "loss", "dpm", "plots")
#: The paper's Franka Kitchen figures (average subtasks of 4 at 1.5 M env steps, 5 seeds).
PAPER_RESULTS: dict[str, str] = {name: spec.paper_result for name, spec in METHOD_SPECS.items()}
PAPER_BUDGET = 1_500_000
#: Episode length of the paper, SPIRL and FrankaKitchen-v1.
PAPER_EPISODE_STEPS = 280
DEFAULT_DATASET = DEFAULT_DATASET_ID
#: Bench folders are run state (replay buffers, checkpoints): outside git, as train's logs/ are.
DEFAULT_OUT = Path("runs") / "bench"
DEFAULT_BUDGET = PAPER_BUDGET
DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_CHECKPOINT_FREQ = 100_000
#: The benchmark's kitchen: the paper's and the env's own 280-step episodes (the results before
#: the 280-paced play data ran 450, ``bench/results/learning*/``). ``env_kwargs`` entries override it.
BENCH_ENV_KWARGS: dict[str, Any] = {"max_episode_steps": 280}
SETTINGS_NAME = "bench.yml"
#: A run's evaluation curve, in its folder ``runs/<method>/seed_<k>/`` (:mod:`~sb3_helios.benchmark.evaluations`).
RUN_CSV = "evaluations.csv"
#: Settings the recorded results depend on: a second invocation must repeat them.
_FIXED_SETTINGS = ("dataset", "tasks", "eval_tasks", "env_kwargs", "eval_freq", "eval_episodes", "hyperparams",
                   "pretrain_epochs", "pretrain_overrides", "priors", "overlap")  # fmt: skip


# --------------------------------------------------------------------------- parsing
def bench_env_kwargs(env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The benchmark's kitchen kwargs: :data:`BENCH_ENV_KWARGS` updated by ``env_kwargs``."""
    return {**BENCH_ENV_KWARGS, **(env_kwargs or {})}


def parse_method_params(items: Sequence[str] | None, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``-params`` of the benchmark: ``KEY:VALUE`` for every method, ``METHOD.KEY:VALUE`` for one; checked per method."""
    per_method: dict[str, dict[str, Any]] = {m: {} for m in methods if m in METHODS}  # others: refused later
    shared: dict[str, Any] = {}
    scoped: list[tuple[str, str, Any]] = []
    for item in items or ():
        key, sep, value = str(item).partition(":")
        if not sep or not key:
            raise HeliosError(
                f"-params expects [METHOD.]KEY:VALUE pairs (e.g. batch_size:64 or bc.bc_epochs:10); got {item!r}"
            )
        method, dot, name = key.strip().rpartition(".")
        if dot and method not in METHODS:
            raise HeliosError(f"-params {key}: unknown method {method!r}; choose one of: {', '.join(METHODS)}")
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
            or (len(parts) == 3 and parts[0] in PRIORS and parts[1] in PRETRAIN_SECTIONS)
        )
        if not ok:
            raise HeliosError(
                f"--pretrain-params expects [PRIOR.]SECTION.KEY:VALUE (sections {', '.join(PRETRAIN_SECTIONS)}; priors "
                f"{', '.join(PRIORS)}), e.g. optim.batch_size:64 or helios.dpm.gamma0:2; got {item!r}"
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
@dataclass(frozen=True)
class BenchConfig:
    """The benchmark's inputs, checked and resolved by :func:`check_inputs`: one object for the scheduler and ``bench.yml``.

    :param given: ``{prior: artifact}`` given instead of pretrained (resolved paths).
    :param needed: the priors the methods train with, in :data:`PRIORS` order.
    :param per_method: ``{method: {key: value}}`` overrides of each method's zoo config.
    :param train_kwargs: the training kitchen (tasks included); ``eval_kwargs`` the evaluation one.
    """

    out: Path
    methods: list[str]
    seeds: list[int]
    n_timesteps: int
    dataset: str | list[str]
    pretrain_epochs: int | None
    overrides: dict[str, Any]
    given: dict[str, str]
    needed: list[str]
    per_method: dict[str, dict[str, Any]]
    train_kwargs: dict[str, Any]
    eval_kwargs: dict[str, Any]
    eval_freq: int
    eval_episodes: int
    checkpoint_freq: int = DEFAULT_CHECKPOINT_FREQ
    save_replay_buffer: bool = True
    keep_replay_buffers: bool = False
    keep_checkpoints: bool = False
    device: str = "auto"
    num_threads: int = 1
    refill: str = "policy"
    verbose: int = 1
    overlap: bool = False

    def settings(self) -> dict[str, Any]:
        """What ``bench.yml`` records (:func:`check_settings` compares the :data:`_FIXED_SETTINGS` among them)."""
        return {
            "dataset": self.dataset, "tasks": self.train_kwargs["tasks"], "eval_tasks": self.eval_kwargs["tasks"],
            "env_kwargs": {k: v for k, v in self.train_kwargs.items() if k != "tasks"}, "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes, "hyperparams": yaml_safe(self.per_method),
            "pretrain_epochs": self.pretrain_epochs, "pretrain_overrides": self.overrides, "priors": self.given,
            "n_timesteps": self.n_timesteps, "methods": self.methods, "seeds": self.seeds,
            # Recorded only when on, so the bench.yml of every earlier (exact-mode) benchmark still matches.
            **({"overlap": True} if self.overlap else {}),
        }  # fmt: skip


def check_inputs(
    *,
    out_dir: str | os.PathLike,
    methods: Sequence[str],
    seeds: Sequence[int],
    n_timesteps: int,
    dataset: str | os.PathLike | Sequence[str | os.PathLike],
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
) -> BenchConfig:
    """Check every input of a benchmark call and resolve it; writes nothing, so a refused call leaves nothing a
    later call would have to repeat. The arguments (and their defaults) are those of
    :func:`~sb3_helios.benchmark.runner.run_learning_benchmark`, which documents them; with ``report_only``
    the output folder and the pretraining configs are not checked (nothing is trained).
    """
    out = Path(out_dir)
    methods = list(dict.fromkeys(methods))
    seeds = [int(s) for s in dict.fromkeys(seeds)]
    n_timesteps = _check_grid(methods, seeds, n_timesteps, workers, eval_freq, eval_episodes, refill, pretrain_epochs)
    given = _given_priors(priors)
    # The shared validation path (sb3_helios.common.validate): every input, before bench.yml or any folder is written.
    if not report_only:
        check_output_dir(out, "--out")
    device = check_device(device)
    checkpoint_freq = check_frequency(checkpoint_freq, "--checkpoint-freq")
    num_threads, verbose = check_num_threads(num_threads), check_verbose(verbose)
    for name, path in given.items():
        check_given_prior(name, path)
    env_kwargs = bench_env_kwargs(check_env_kwargs(env_kwargs))
    train_kwargs = default_env_kwargs(tasks, env_kwargs)
    eval_kwargs = default_env_kwargs(eval_tasks or train_kwargs["tasks"], env_kwargs)
    per_method = {m: _checked_hyperparams(m, (hyperparams or {}).get(m)) for m in methods}
    overrides = yaml_safe(dict(pretrain_overrides or {}))
    needed = sorted({PRIOR_OF[m] for m in methods} - {None}, key=PRIORS.index)  # type: ignore[arg-type]
    if not report_only:
        _check_pretrain_configs([name for name in needed if name not in given], overrides)
        if _needs_dataset(out, methods, needed, given):
            check_datasets(dataset, collected=(DEFAULT_DATASET,))  # the default is collected when missing
    dataset_text = dataset_record(dataset)
    return BenchConfig(
        out, methods, seeds, n_timesteps, dataset_text, pretrain_epochs, overrides, given, needed, per_method, train_kwargs,
        eval_kwargs, int(eval_freq), int(eval_episodes), int(checkpoint_freq), bool(save_replay_buffer),
        bool(keep_replay_buffers), bool(keep_checkpoints), device, int(num_threads), refill, int(verbose), bool(overlap),
    )  # fmt: skip


def _check_grid(methods: list[str], seeds: list[int], n_timesteps: int, workers: int, eval_freq: int, eval_episodes: int,
                refill: str, pretrain_epochs: int | None) -> int:  # fmt: skip
    """Methods, seeds, the counts and the refill; returns the budget as an int."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise HeliosError(f"unknown method(s) {unknown}; choose from: {', '.join(METHODS)}")
    if not seeds or min(seeds) < 0:
        raise HeliosError(f"--seeds must be one or more integers >= 0; got {seeds}")
    n_timesteps = int_like(n_timesteps, "-n")
    for name, value, low in (("-n", n_timesteps, 1), ("--workers", workers, 1), ("--eval-freq", eval_freq, 1),
                             ("--eval-episodes", eval_episodes, 1)):  # fmt: skip
        if int(value) < low:
            raise HeliosError(f"{name} must be >= {low}; got {value}")
    check_refill(refill)
    if pretrain_epochs is not None and int(pretrain_epochs) < 1:
        raise HeliosError(f"--pretrain-epochs must be >= 1; got {pretrain_epochs}")
    return n_timesteps


def _needs_dataset(out: Path, methods: Sequence[str], needed: Sequence[str], given: Mapping[str, str]) -> bool:
    """Whether this call reads the dataset: a method clones from it (bc) or a prior is still to pretrain on it."""
    to_pretrain = [name for name in needed if name not in given and not (out / "priors" / name / PRIOR_FILES[name]).is_file()]
    return bool(to_pretrain) or any(METHOD_SPECS[m].needs_dataset for m in methods)


def _given_priors(priors: Mapping[str, str | os.PathLike] | None) -> dict[str, str]:
    """``{prior: recorded path or shipped name}`` of the artifacts given; each must name a prior and exist."""
    given = {k: prior_record(v) for k, v in (priors or {}).items() if v is not None}
    for name, path in given.items():
        if name not in PRIORS:
            raise HeliosError(f"unknown prior {name!r}; priors are: {', '.join(PRIORS)}")
        if not resolve_prior(path).is_file():
            raise HeliosError(f"the given {name} prior {path!r} does not exist (shipped priors: {shipped_names()})")
    return given


def _checked_hyperparams(method: str, values: Mapping[str, Any] | None) -> dict[str, Any]:
    """``method``'s overrides: valid keys (the budget is -n), and values valid over its zoo config."""
    values = dict(values or {})
    bad = sorted(set(values) - (set(valid_hyperparam_keys(method)) - {"n_timesteps"}))
    if bad:
        raise HeliosError(f"hyperparameter(s) {bad} are not valid for {method}")
    try:
        check_hyperparam_values({**load_hyperparams(method, KITCHEN_ENV_ID), **values})
    except HeliosError as exc:
        raise HeliosError(f"{method}: {exc}") from None
    return values


def _check_pretrain_configs(priors: Sequence[str], overrides: Mapping[str, Any]) -> None:
    """The pretraining config of each prior to pretrain here: refused now, not in a worker."""
    from sb3_helios.skills.pretrain import load_config

    for name in priors:
        try:
            load_config(PRIOR_CONFIGS[name], prior_overrides(overrides, name))
        except HeliosError as exc:
            raise HeliosError(f"--pretrain-params for the {name} prior: {exc}") from None


def check_given_prior(name: str, path: str) -> None:
    """Refuse a ``--prior-<name>`` artifact of the wrong kind (or damaged) up front, with a one-line error.

    helios needs a skill model with its DPM, spirl a skill model (its DPM, if any, is not used),
    flat_prior a flat action prior; each must fit the kitchen (59-D observations, 9-D actions).
    """
    flag = f"--prior-{'flat' if name == 'flat_prior' else name}"
    try:
        if PRIOR_SPECS[name].kind == "flat":
            from sb3_helios.baselines import FlatActionPrior

            artifact = FlatActionPrior.load(path)
        else:
            from sb3_helios.skills.skill_model import SkillModel

            artifact = SkillModel.load(path)
    except HeliosError as exc:
        raise HeliosError(f"{flag}: {exc}") from None
    dims = (int(artifact.obs_dim), int(artifact.action_dim))
    if dims != (59, 9):
        raise HeliosError(f"{flag} {path!r} has obs_dim={dims[0]}, action_dim={dims[1]}; the kitchen needs 59 and 9")
    if name == "helios" and getattr(artifact, "dpm", None) is None:
        raise HeliosError(f"{flag} {path!r} is a skill model without a DPM (a SPIRL prior); pass it as --prior-spirl, "
                          "or a prior pretrained with the kitchen config")  # fmt: skip


# --------------------------------------------------------------------------- the folder's settings
def read_settings(out: Path) -> dict[str, Any]:
    """The bench folder's recorded settings (``bench.yml``; {} without one)."""
    path = out / SETTINGS_NAME
    saved = read_yaml(path, "benchmark settings") if path.is_file() else {}
    return saved if isinstance(saved, dict) else {}


def has_results(out: Path) -> bool:
    """Whether the bench folder holds anything made with its recorded settings: a run or a (partial) prior."""
    runs = out / "runs"
    if runs.is_dir() and (
        any(runs.glob(f"*/seed_*/{RUN_CSV}")) or any(runs.glob(f"*/seed_*/*/{KITCHEN_ENV_ID}_*/{KITCHEN_ENV_ID}/args.yml"))
    ):
        return True
    priors = out / "priors"
    return priors.is_dir() and any(any(priors.glob(f"*/{name}")) for name in ("checkpoint.pt", *set(PRIOR_FILES.values())))


def check_settings(out: Path, settings: dict[str, Any]) -> None:
    """Refuse settings that differ from those of the results already in ``out``; then record them.

    The run list and the budget may change; hyperparameters are compared for the methods both
    invocations run (a method added later brings its own).
    """
    path = out / SETTINGS_NAME
    record = dict(settings)
    # Settings of a call that made nothing (it failed before any run or prior started) bind no one.
    if path.is_file() and has_results(out):
        old = read_settings(out)
        if old.get("dataset") is not None:  # as a record, so that a literal ~ written by older code still matches
            old["dataset"] = dataset_record(old["dataset"])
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
    atomic_write_text(yaml.safe_dump(yaml_safe(record), sort_keys=False), path)
