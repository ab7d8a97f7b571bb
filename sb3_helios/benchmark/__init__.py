"""The learning benchmark: methods x seeds x env-step budget on one env (default: the default domain's), one protocol for all.

The env is a domain of :mod:`sb3_helios.domains` (``--env``; its kwargs, tasks, play data and the
pretraining config of each prior), the methods are the registry's (:mod:`sb3_helios.methods`; their
priors, whether they read the dataset, the comparison the report draws). Each method is trained by
:func:`sb3_helios.train.train` (its ``zoo_configs/<method>.yml`` entry for the env) with the priors
it needs pretrained first, once per benchmark with seed 0 with the domain's config of each prior
(:attr:`~sb3_helios.domains.DomainSpec.prior_configs`; a prior serves every method that names it,
as ``spirl``'s decoder serves ``ssp``), or given. Every run
is evaluated by the same callback every ``eval_freq`` env steps (and before training): the
deterministic AND the stochastic policy, ``eval_episodes`` episodes each, episode i seeded
``EVAL_SEED + i`` for every method, seed and evaluation point, with the torch RNG of training
untouched (the protocol of :mod:`sb3_helios.training.evaluation`). An evaluation point is
recorded at its grid value ``k * eval_freq`` (a skill agent crosses it by less than one skill).
If training ends between two grid points (a skill agent's skill budget can cover slightly fewer
env steps than the budget, as episodes cut skills short), the final policy is evaluated too and
recorded at the budget; a finished run from before this rule gets that point from its final zip
on the next invocation. The report's table and figure hold finished runs only; the others are
listed as in progress.

Runs go to a backend (:mod:`sb3_helios.backends`: worker processes, Ray tasks or Slurm jobs),
which decides where each resumable :func:`execute_run` executes. A run whose final zip holds its
budget is not redone; any other run with a snapshot (a checkpoint, or the zip saved on Ctrl-C)
resumes through ``train(resume=True)`` with its replay buffer; a run without one starts over.
Layout of the bench folder::

    bench.yml                     the settings results depend on, the env id among them (checked on every
                                  invocation; one without an env id is a kitchen bench); its paths (a given
                                  prior, a dataset directory) relative to the folder, as each run's args.yml
                                  records its own, so a folder copied beside its priors still resumes (and
                                  written_in, the folder it was written in: one moved alone finds them there)
    priors/<prior>/               pretraining runs (skill_model.pt or flat_prior.pt, metrics.csv)
    runs/<method>/seed_<k>/       train()'s log folder (<method>/<env id>_1/...) and the
                                  run's evaluations.csv
    logs/                         one log per pretraining and per run (appended on resume)
    phase1/                       each prior's metrics.csv, phase1.png (loss and DPM clusters)
    evaluations.csv, learning_curves.png, performance_profile.png, results.md

One module per job; this one re-exports their public names (``from sb3_helios.benchmark import ...``):

- :mod:`~sb3_helios.benchmark.settings`: defaults, ``-params`` parsing, the checked inputs
  (:class:`BenchConfig`), ``bench.yml``.
- :mod:`~sb3_helios.benchmark.evaluations`: the learning-curve callback and ``evaluations.csv``.
- :mod:`~sb3_helios.benchmark.jobs`: one run or one pretraining, resumable, as a backend executes it.
- :mod:`~sb3_helios.benchmark.runner`: :func:`run_learning_benchmark`, the scheduler's input.
- :mod:`~sb3_helios.benchmark.report`: ``results.md`` and its tables (figures: :mod:`sb3_helios.plots`).
- :mod:`~sb3_helios.benchmark.stats`: the report's statistics (Welch gaps, published SPIRL, rliable's IQM and profiles).
"""

from sb3_helios.benchmark.evaluations import (
    CSV_COLUMNS,
    EVAL_SEED,
    MODES,
    WALL_TIME_ATTR,
    LearningCurveCallback,
    curve_row,
    env_steps_of,
    read_rows,
    write_rows,
)
from sb3_helios.benchmark.jobs import (
    PretrainSpec,
    RunOutcome,
    RunSpec,
    curve_callback,
    env_id_of,
    evaluate_final_point,
    execute_pretrain,
    execute_run,
    final_zip_steps,
    lacks_final_point,
    run_dir_of,
    run_folder_state,
    run_state,
)
from sb3_helios.benchmark.report import (
    LATE_POINTS,
    BenchResult,
    PriorFacts,
    collect_rows,
    final_rows,
    late_means,
    prior_facts,
    published_run_finished,
    rliable_section,
    run_finished,
    seed_curves,
    split_finished,
    write_report,
)
from sb3_helios.benchmark.runner import ensure_play_data, report_from_disk, run_learning_benchmark, schedule
from sb3_helios.benchmark.settings import (
    DEFAULT_BACKEND,
    DEFAULT_BUDGET,
    DEFAULT_CHECKPOINT_FREQ,
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_FREQ,
    DEFAULT_OUT,
    DEFAULT_SEEDS,
    DEFAULT_WORKERS,
    PAPER_BUDGET,
    PAPER_EPISODE_STEPS,
    PRETRAIN_SECTIONS,
    PRIOR_OF,
    RUN_CSV,
    SETTINGS_NAME,
    UNRECORDED_ENV_ID,
    BenchConfig,
    bench_defaults,
    bench_domain,
    check_given_prior,
    check_inputs,
    check_settings,
    default_env_id,
    default_methods,
    has_results,
    parse_method_params,
    parse_pretrain_params,
    prior_artifact,
    prior_flag,
    prior_of,
    prior_order,
    prior_overrides,
    read_settings,
    recorded_env_id,
    write_settings,
)
from sb3_helios.train import read_yaml  # bench scripts import it from here

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_BACKEND",
    "DEFAULT_BUDGET",
    "DEFAULT_CHECKPOINT_FREQ",
    "DEFAULT_EVAL_EPISODES",
    "DEFAULT_EVAL_FREQ",
    "DEFAULT_OUT",
    "DEFAULT_SEEDS",
    "DEFAULT_WORKERS",
    "EVAL_SEED",
    "LATE_POINTS",
    "MODES",
    "PAPER_BUDGET",
    "PAPER_EPISODE_STEPS",
    "PRETRAIN_SECTIONS",
    "PRIOR_OF",
    "RUN_CSV",
    "SETTINGS_NAME",
    "UNRECORDED_ENV_ID",
    "WALL_TIME_ATTR",
    "BenchConfig",
    "BenchResult",
    "LearningCurveCallback",
    "PretrainSpec",
    "PriorFacts",
    "RunOutcome",
    "RunSpec",
    "bench_defaults",
    "bench_domain",
    "check_given_prior",
    "check_inputs",
    "check_settings",
    "collect_rows",
    "curve_callback",
    "curve_row",
    "default_env_id",
    "default_methods",
    "ensure_play_data",
    "env_id_of",
    "env_steps_of",
    "evaluate_final_point",
    "execute_pretrain",
    "execute_run",
    "final_rows",
    "final_zip_steps",
    "has_results",
    "lacks_final_point",
    "late_means",
    "parse_method_params",
    "parse_pretrain_params",
    "prior_artifact",
    "prior_facts",
    "prior_flag",
    "prior_of",
    "prior_order",
    "prior_overrides",
    "published_run_finished",
    "read_rows",
    "read_settings",
    "read_yaml",
    "recorded_env_id",
    "report_from_disk",
    "rliable_section",
    "run_dir_of",
    "run_finished",
    "run_folder_state",
    "run_learning_benchmark",
    "run_state",
    "schedule",
    "seed_curves",
    "split_finished",
    "write_report",
    "write_rows",
    "write_settings",
]
