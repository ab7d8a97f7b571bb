"""The learning benchmark: methods x seeds x env-step budget on FrankaKitchen-v1, one protocol for all.

Each method is trained by :func:`sb3_helios.train.train` (its ``zoo_configs/<method>.yml``) with
the priors it needs pretrained first, once per benchmark with seed 0 (``helios``: config
``kitchen``; ``spirl``: config ``spirl``, also the decoder of ``ssp``, the skill-space policy
without a prior of the SPIRL paper; ``flat_prior``: config ``flat_prior``), or given. Every run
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

    bench.yml                     the settings results depend on (checked on every invocation)
    priors/<prior>/               pretraining runs (skill_model.pt or flat_prior.pt, metrics.csv)
    runs/<method>/seed_<k>/       train()'s log folder (<method>/FrankaKitchen-v1_1/...) and the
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
    evaluate_final_point,
    execute_pretrain,
    execute_run,
    final_zip_steps,
    lacks_final_point,
    run_dir_of,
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
from sb3_helios.benchmark.runner import report_from_disk, run_learning_benchmark, schedule
from sb3_helios.benchmark.settings import (
    BENCH_ENV_KWARGS,
    DEFAULT_BUDGET,
    DEFAULT_CHECKPOINT_FREQ,
    DEFAULT_DATASET,
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_FREQ,
    DEFAULT_OUT,
    DEFAULT_SEEDS,
    METHODS,
    PAPER_BUDGET,
    PAPER_EPISODE_STEPS,
    PAPER_RESULTS,
    PRETRAIN_SECTIONS,
    PRIOR_CONFIGS,
    PRIOR_FILES,
    PRIOR_OF,
    PRIORS,
    RUN_CSV,
    SETTINGS_NAME,
    BenchConfig,
    bench_env_kwargs,
    check_given_prior,
    check_inputs,
    check_settings,
    has_results,
    parse_method_params,
    parse_pretrain_params,
    prior_overrides,
    read_settings,
)
from sb3_helios.train import read_yaml  # bench scripts import it from here

__all__ = [
    "BENCH_ENV_KWARGS",
    "CSV_COLUMNS",
    "DEFAULT_BUDGET",
    "DEFAULT_CHECKPOINT_FREQ",
    "DEFAULT_DATASET",
    "DEFAULT_EVAL_EPISODES",
    "DEFAULT_EVAL_FREQ",
    "DEFAULT_OUT",
    "DEFAULT_SEEDS",
    "EVAL_SEED",
    "LATE_POINTS",
    "METHODS",
    "MODES",
    "PAPER_BUDGET",
    "PAPER_EPISODE_STEPS",
    "PAPER_RESULTS",
    "PRETRAIN_SECTIONS",
    "PRIORS",
    "PRIOR_CONFIGS",
    "PRIOR_FILES",
    "PRIOR_OF",
    "RUN_CSV",
    "SETTINGS_NAME",
    "WALL_TIME_ATTR",
    "BenchConfig",
    "BenchResult",
    "LearningCurveCallback",
    "PretrainSpec",
    "PriorFacts",
    "RunOutcome",
    "RunSpec",
    "bench_env_kwargs",
    "check_given_prior",
    "check_inputs",
    "check_settings",
    "collect_rows",
    "curve_callback",
    "curve_row",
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
    "prior_facts",
    "prior_overrides",
    "published_run_finished",
    "read_rows",
    "read_settings",
    "read_yaml",
    "report_from_disk",
    "rliable_section",
    "run_dir_of",
    "run_finished",
    "run_learning_benchmark",
    "run_state",
    "schedule",
    "seed_curves",
    "split_finished",
    "write_report",
    "write_rows",
]
