"""The learning benchmark's driver: check the inputs, record the settings, schedule what is left on a backend, write the report."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from sb3_helios.benchmark.final import FINAL_CSV, evaluate_finals
from sb3_helios.benchmark.jobs import PretrainSpec, RunOutcome, RunSpec, lacks_final_point, run_state
from sb3_helios.benchmark.report import BenchResult, write_report
from sb3_helios.benchmark.settings import (
    BenchConfig,
    bench_domain,
    check_bench_folder,
    check_inputs,
    check_settings,
    collected_datasets,
    prior_artifact,
    prior_of,
    prior_order,
    prior_overrides,
    read_settings,
    recorded_env_id,
)
from sb3_helios.common.io import writer_lock
from sb3_helios.methods import METHODS as METHOD_SPECS


def run_learning_benchmark(
    out_dir: str | os.PathLike = BenchConfig.out,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] = BenchConfig.seeds,
    n_timesteps: int = BenchConfig.n_timesteps,
    dataset: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
    workers: int = BenchConfig.workers,
    pretrain_epochs: int | None = None,
    pretrain_overrides: Mapping[str, Any] | None = None,
    priors: Mapping[str, str | os.PathLike] | None = None,
    eval_freq: int = BenchConfig.eval_freq,
    eval_episodes: int = BenchConfig.eval_episodes,
    tasks: Sequence[str] | None = None,
    eval_tasks: Sequence[str] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    checkpoint_freq: int = BenchConfig.checkpoint_freq,
    save_replay_buffer: bool = BenchConfig.save_replay_buffer,
    keep_replay_buffers: bool = BenchConfig.keep_replay_buffers,
    keep_checkpoints: bool = BenchConfig.keep_checkpoints,
    device: str = BenchConfig.device,
    num_threads: int = BenchConfig.num_threads,
    report_only: bool = False,
    refill: str = BenchConfig.refill,
    verbose: int = BenchConfig.verbose,
    overlap: bool = BenchConfig.overlap,
    env_id: str | None = None,
    backend: str = BenchConfig.backend,
    backend_options: Mapping[str, Any] | None = None,
    final_episodes: int = BenchConfig.final_episodes,
) -> BenchResult:
    """Run (or continue) the learning benchmark in ``out_dir`` and write its report; see :mod:`sb3_helios.benchmark`.

    The defaults are :class:`~sb3_helios.benchmark.settings.BenchConfig`'s (the ones ``helios-sb3 bench`` shows).

    :param methods: registered methods (:mod:`sb3_helios.methods`; None: all of them, in registration order).
    :param seeds: training seeds (one run per method and seed).
    :param n_timesteps: env-step budget of each run (a larger one on a later call extends
        finished runs: they resume from their final zip, with an empty replay buffer unless
        ``keep_replay_buffers``, which a warm-up of ``learning_starts`` env steps refills before
        training resumes, with ``refill``'s actions; see :func:`sb3_helios.train.defer_training_to_refill`).
    :param dataset: Minari id or dataset directory for the pretraining and BC (a list: their episodes together;
        None: the domain's play data, collected once if missing).
    :param workers: parallel worker processes (``local``), or runs at a time on a local Ray instance.
    :param pretrain_epochs: epochs of every pretraining (None: each config's).
    :param pretrain_overrides: pretraining config sections for every prior (``{"optim": {...}}``)
        and/or for one (``{"helios": {"dpm": {...}}}``).
    :param priors: artifacts to use instead of pretraining, ``{prior: path}`` (prior names of
        :data:`sb3_helios.methods.PRIORS`); each must fit the env.
    :param eval_freq: env steps between evaluation points; ``eval_episodes`` episodes per mode.
    :param tasks: training tasks of an env with a task list (default: its domain's; the kitchen's: the four of
        the paper); ``eval_tasks`` those the policies are evaluated on (default: ``tasks``; another list gives a
        zero-shot transfer).
    :param env_kwargs: env kwargs of training and evaluation, over the domain's ``default_env_kwargs`` (the
        kitchen's: its own 280-step episodes, as the paper).
    :param hyperparams: ``{method: {key: value}}`` overrides of the methods' zoo configs.
    :param checkpoint_freq: env steps between checkpoints (what an interrupted run resumes from).
    :param save_replay_buffer: save the replay buffer with each checkpoint (a faithful resume).
    :param keep_checkpoints: keep a finished run's intermediate checkpoints.
    :param report_only: write the report from the runs on disk; train nothing.
    :param overlap: every run steps its env in a worker process while the gradient step runs
        (``helios-sb3 train --overlap``, :mod:`sb3_helios.helios_sac.overlap`: the first action of
        each rollout comes from the policy one update earlier); recorded in ``bench.yml``.
    :param env_id: the env (a :mod:`sb3_helios.domains` id; None: the default domain's, FrankaKitchen-v1);
        recorded in ``bench.yml``.
    :param backend: where the runs execute, a name of :data:`sb3_helios.backends.BACKENDS`:
        ``local`` (worker processes), ``ray`` (Ray tasks), ``slurm`` (Slurm jobs via submitit).
    :param final_episodes: once every run has finished, each final zip plays this many held-out episodes per
        policy mode (:mod:`sb3_helios.benchmark.final`, ``final_evaluations.csv``; those already evaluated are
        kept; 0: none); the report sets them beside the last curve points.
    :param backend_options: the backend's own options (``{"address": "auto", "num_cpus": 2}`` for
        ``ray``; ``{"partition": "gpu", "time": 600}`` for ``slurm``; see each backend class).
    """
    # Every input but the backend's, checked before anything is written (the defaults above are the only ones).
    inputs = dict(locals())  # the parameters: nothing else is bound yet
    del inputs["backend_options"]
    config = check_inputs(**inputs)
    if report_only:
        check_bench_folder(config.out)
    runner = None
    if not report_only:
        from sb3_helios.backends import make_backend

        options = dict(backend_options or {})
        if config.backend in ("local", "ray"):
            options.setdefault("workers", config.workers)
        runner = make_backend(config.backend, **options)  # its options checked too, before anything is written
        runner.preflight()  # (a cluster it must reach: reached now, not after bench.yml is written)
    config.out.mkdir(parents=True, exist_ok=True)
    with writer_lock(config.out, "bench folder"):  # one bench at a time in a folder: two would train the same runs
        if runner is None:
            return report_from_disk(config)
        check_settings(config.out, config.settings())
        needs_data = any(METHOD_SPECS[m].needs_dataset for m in config.methods) or any(
            p not in config.given for p in config.needed
        )
        if needs_data:
            ensure_play_data(config, progress=verbose >= 1)  # collected once if missing (a few minutes)
        outcomes, prior_paths = schedule(config, runner)
        if config.final_episodes > 0:
            evaluate_final_runs(config, verbose >= 1)
        return write_report(config.out, outcomes, prior_paths, config.n_timesteps, config.eval_tasks, set(config.given),
                            env_id=config.env_id)  # fmt: skip


def ensure_play_data(config: BenchConfig, progress: bool = True) -> None:
    """Collect the domain's default play data once (``DomainSpec.collect``) if the bench reads it and it is missing."""
    from sb3_helios.data.minari_data import is_several
    from sb3_helios.data.minari_io import dataset_exists, resolve_output

    domain = bench_domain(config.env_id)
    names = [str(d) for d in (config.dataset if is_several(config.dataset) else [config.dataset])]
    for dataset_id in collected_datasets(domain):
        if dataset_id in names and not dataset_exists(resolve_output(dataset_id)[1]):
            domain.collect(workers=max(1, min(4, os.cpu_count() or 1)), progress=progress)


def evaluate_final_runs(config: BenchConfig, verbose: bool = True) -> None:
    """The held-out final evaluation of every run whose final zip holds its budget, once every run has finished.

    Left out while a run is unfinished (an interrupted bench, a failed run): its numbers would mix
    budgets; the next call that finishes them evaluates all.
    """
    specs = [_run_spec(config, config.out, method, seed) for method in config.methods for seed in config.seeds]
    if any(run_state(spec) != "done" for spec in specs):
        if verbose:
            print("final evaluation: skipped until every run has finished")
        return
    runs = [(spec.method, spec.seed, spec.run_dir / f"{spec.env_id}.zip") for spec in specs]
    evaluate_finals(config.out / FINAL_CSV, runs, config.eval_kwargs, config.final_episodes, config.env_id,
                    log=print if verbose else (lambda _: None))  # fmt: skip


def report_from_disk(config: BenchConfig) -> BenchResult:
    """The report of the runs on disk (``--report-only``): the folder's recorded settings win over the call's defaults."""
    out, saved = config.out, read_settings(config.out)
    given = dict(saved.get("priors") or config.given)
    used = {prior_of(m) for m in saved.get("methods") or config.methods} - {None}
    prior_paths = {name: given.get(name, str(out / "priors" / name / prior_artifact(name))) for name in prior_order(used)}  # type: ignore[arg-type]
    eval_tasks = list(saved.get("eval_tasks") or config.eval_tasks)
    env_id = recorded_env_id(saved) or config.env_id
    return write_report(out, [], prior_paths, int(saved.get("n_timesteps", config.n_timesteps)), eval_tasks, set(given),
                        env_id=env_id)  # fmt: skip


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
    domain = bench_domain(config.env_id)
    jobs = []
    for name in config.needed:
        if name in prior_paths:
            continue
        spec = PretrainSpec(name, domain.prior_config(name), config.dataset, str(out / "priors" / name),  # type: ignore[arg-type]
                            str(out / "logs" / f"pretrain_{name}.log"), config.pretrain_epochs,
                            prior_overrides(config.overrides, name), device, config.num_threads)  # fmt: skip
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
        refill=config.refill, overlap=config.overlap, env_id=config.env_id,
    )  # fmt: skip
