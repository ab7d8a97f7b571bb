"""The learning benchmark's driver: check the inputs, record the settings, schedule what is left on a backend, write the report."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from sb3_helios.benchmark.jobs import PretrainSpec, RunOutcome, RunSpec, lacks_final_point, run_state
from sb3_helios.benchmark.report import BenchResult, write_report
from sb3_helios.benchmark.settings import (
    DEFAULT_BUDGET,
    DEFAULT_CHECKPOINT_FREQ,
    DEFAULT_DATASET,
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_FREQ,
    DEFAULT_OUT,
    DEFAULT_SEEDS,
    METHODS,
    PRIOR_FILES,
    PRIOR_OF,
    PRIORS,
    BenchConfig,
    check_inputs,
    check_settings,
    prior_overrides,
    read_settings,
)
from sb3_helios.common.io import writer_lock
from sb3_helios.methods import METHODS as METHOD_SPECS


def run_learning_benchmark(
    out_dir: str | os.PathLike = DEFAULT_OUT,
    methods: Sequence[str] = METHODS,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    n_timesteps: int = DEFAULT_BUDGET,
    dataset: str | os.PathLike | Sequence[str | os.PathLike] = DEFAULT_DATASET,
    workers: int = 2,
    pretrain_epochs: int | None = None,
    pretrain_overrides: Mapping[str, Any] | None = None,
    priors: Mapping[str, str | os.PathLike] | None = None,
    eval_freq: int = DEFAULT_EVAL_FREQ,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    tasks: Sequence[str] | None = None,
    eval_tasks: Sequence[str] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    checkpoint_freq: int = DEFAULT_CHECKPOINT_FREQ,
    save_replay_buffer: bool = True,
    keep_replay_buffers: bool = False,
    keep_checkpoints: bool = False,
    device: str = "auto",
    num_threads: int = 1,
    report_only: bool = False,
    refill: str = "policy",
    verbose: int = 1,
    overlap: bool = False,
    backend: str = "local",
    backend_options: Mapping[str, Any] | None = None,
) -> BenchResult:
    """Run (or continue) the learning benchmark in ``out_dir`` and write its report; see :mod:`sb3_helios.benchmark`.

    :param methods: of :data:`~sb3_helios.benchmark.settings.METHODS`.
    :param seeds: training seeds (one run per method and seed).
    :param n_timesteps: env-step budget of each run (a larger one on a later call extends
        finished runs: they resume from their final zip, with an empty replay buffer unless
        ``keep_replay_buffers``, which a warm-up of ``learning_starts`` env steps refills before
        training resumes, with ``refill``'s actions; see :func:`sb3_helios.train.defer_training_to_refill`).
    :param dataset: Minari id or dataset directory for the pretraining and BC (a list: their episodes together).
    :param workers: parallel worker processes (``local``), or runs at a time on a local Ray instance.
    :param pretrain_epochs: epochs of every pretraining (None: the configs' 100).
    :param pretrain_overrides: pretraining config sections for every prior (``{"optim": {...}}``)
        and/or for one (``{"helios": {"dpm": {...}}}``).
    :param priors: artifacts to use instead of pretraining: ``{"helios": path, "spirl": path,
        "flat_prior": path}``.
    :param eval_freq: env steps between evaluation points; ``eval_episodes`` episodes per mode.
    :param tasks: training tasks (default: the four of the paper); ``eval_tasks`` those the
        policies are evaluated on (default: ``tasks``; another list gives a zero-shot transfer).
    :param env_kwargs: kitchen kwargs of training and evaluation, over
        :data:`~sb3_helios.benchmark.settings.BENCH_ENV_KWARGS` (the env's own 280-step episodes, as the paper).
    :param hyperparams: ``{method: {key: value}}`` overrides of the methods' zoo configs.
    :param checkpoint_freq: env steps between checkpoints (what an interrupted run resumes from).
    :param save_replay_buffer: save the replay buffer with each checkpoint (a faithful resume).
    :param keep_checkpoints: keep a finished run's intermediate checkpoints.
    :param report_only: write the report from the runs on disk; train nothing.
    :param overlap: every run steps its env in a worker process while the gradient step runs
        (``helios-sb3 train --overlap``, :mod:`sb3_helios.helios_sac.overlap`: the first action of
        each rollout comes from the policy one update earlier); recorded in ``bench.yml``.
    :param backend: where the runs execute, a name of :data:`sb3_helios.backends.BACKENDS`:
        ``local`` (worker processes), ``ray`` (Ray tasks), ``slurm`` (Slurm jobs via submitit).
    :param backend_options: the backend's own options (``{"address": "auto", "num_cpus": 2}`` for
        ``ray``; ``{"partition": "gpu", "time": 600}`` for ``slurm``; see each backend class).
    """
    # Every input but the backend's, checked before anything is written (the defaults above are the only ones).
    inputs = dict(locals())  # the parameters: nothing else is bound yet
    del inputs["backend"], inputs["backend_options"]
    config = check_inputs(**inputs)
    runner = None
    if not report_only:
        from sb3_helios.backends import make_backend

        options = dict(backend_options or {})
        if backend in ("local", "ray"):
            options.setdefault("workers", int(workers))
        runner = make_backend(backend, **options)  # its options checked too, before anything is written
    config.out.mkdir(parents=True, exist_ok=True)
    with writer_lock(config.out, "bench folder"):  # one bench at a time in a folder: two would train the same runs
        if runner is None:
            return report_from_disk(config)
        check_settings(config.out, config.settings())
        needs_data = any(METHOD_SPECS[m].needs_dataset for m in config.methods) or any(
            p not in config.given for p in config.needed
        )
        if needs_data:
            from sb3_helios.data.collect import ensure_named_default

            ensure_named_default(config.dataset, progress=verbose >= 1)  # collected once if missing (a few minutes)
        outcomes, prior_paths = schedule(config, runner)
        return write_report(config.out, outcomes, prior_paths, config.n_timesteps, config.eval_kwargs["tasks"],
                            set(config.given))  # fmt: skip


def report_from_disk(config: BenchConfig) -> BenchResult:
    """The report of the runs on disk (``--report-only``): the folder's recorded settings win over the call's defaults."""
    out, saved = config.out, read_settings(config.out)
    given = dict(saved.get("priors") or config.given)
    used = {PRIOR_OF.get(m) for m in saved.get("methods") or config.methods} - {None}
    prior_paths = {name: given.get(name, str(out / "priors" / name / PRIOR_FILES[name])) for name in PRIORS if name in used}
    eval_tasks = list(saved.get("eval_tasks") or config.eval_kwargs["tasks"])
    return write_report(out, [], prior_paths, int(saved.get("n_timesteps", config.n_timesteps)), eval_tasks, set(given))


def schedule(config: BenchConfig, backend: Any) -> tuple[list[RunOutcome], dict[str, str]]:
    """What to run: the priors to pretrain and every unfinished run, handed to ``backend``, which decides where.

    Returns each run's outcome (in method, then seed order) and ``{prior: artifact}`` of the priors used.
    """
    out = config.out.resolve()  # the jobs may run in another working directory, or on another machine
    prior_paths, pretrain_jobs = _pretrain_jobs(config, out)
    specs = [_run_spec(config, out, method, seed) for method in config.methods for seed in config.seeds]
    outcomes: dict[tuple[str, int], RunOutcome] = {}
    todo, final_points = [], 0
    for spec in specs:
        state = run_state(spec)
        if state == "done" and not lacks_final_point(spec):
            outcomes[(spec.method, spec.seed)] = RunOutcome(spec.method, spec.seed, "done", spec.log_path)
        else:
            todo.append(spec)
            final_points += state == "done"
    if config.verbose >= 1:
        finals = f", {final_points} to evaluate at their budget" if final_points else ""
        print(f"bench {out}: {len(specs) - len(todo)} of {len(specs)} runs finished earlier{finals}; "
              f"{len(pretrain_jobs)} prior(s) to pretrain, {len(todo) - final_points} run(s) to train "
              f"on {backend.describe()}")  # fmt: skip
    if todo:
        outcomes.update(backend.run(out, pretrain_jobs, todo, prior_paths, config.verbose))
    return [outcomes[(s.method, s.seed)] for s in specs], prior_paths


def _pretrain_jobs(config: BenchConfig, out: Path) -> tuple[dict[str, str], list[PretrainSpec]]:
    """``{prior: artifact}`` of the priors given or pretrained earlier, and a job for each of the others."""
    prior_paths = {name: path for name, path in config.given.items() if name in config.needed}
    device = ("cuda" if torch.cuda.is_available() else "cpu") if config.device == "auto" else config.device
    jobs = []
    for name in config.needed:
        if name in prior_paths:
            continue
        spec = PretrainSpec(name, config.dataset, str(out / "priors" / name), str(out / "logs" / f"pretrain_{name}.log"),
                            config.pretrain_epochs, prior_overrides(config.overrides, name), device, config.num_threads)  # fmt: skip
        if spec.artifact.is_file():
            prior_paths[name] = str(spec.artifact)
        else:
            jobs.append(spec)
    return prior_paths, jobs


def _run_spec(config: BenchConfig, out: Path, method: str, seed: int) -> RunSpec:
    """The job of one run (its prior is filled in by the scheduler once pretrained)."""
    return RunSpec(
        method=method, seed=seed, n_timesteps=config.n_timesteps, folder=str(out / "runs" / method / f"seed_{seed}"),
        log_path=str(out / "logs" / f"{method}_seed{seed}.log"), prior=None,
        dataset=config.dataset if METHOD_SPECS[method].needs_dataset else None, hyperparams=config.per_method[method],
        env_kwargs=config.train_kwargs, eval_env_kwargs=config.eval_kwargs, eval_freq=config.eval_freq,
        eval_episodes=config.eval_episodes, checkpoint_freq=config.checkpoint_freq,
        save_replay_buffer=config.save_replay_buffer, keep_replay_buffers=config.keep_replay_buffers,
        keep_checkpoints=config.keep_checkpoints, device=config.device, num_threads=config.num_threads, verbose=1,
        refill=config.refill,
        overlap=config.overlap,
    )  # fmt: skip
