"""Phase II experiment manager: one RL Zoo-style training run of any registered method (:mod:`sb3_helios.methods`).

The part of RL Zoo's ``ExperimentManager`` this project needs, with what rl_zoo3 lacks: env-step
budgets, ``--resume`` on the run's own grid, the replay-buffer refill, bc's cloning, atomic
writes. :func:`plan_run` checks and resolves every input (writing nothing), :func:`train` builds
the envs, the model and the callbacks, learns and saves. Output in
``<log_folder>/<algo>/<env>_<N>/`` (``<env>.zip``, ``best_model.zip``, ``evaluations.npz``,
``0.monitor.csv``, ``<env>/config.yml``, ``<env>/args.yml``).

Budgets (``n_timesteps``, ``learning_starts``, ``eval_freq``, ``save_freq``) are given in
*environment* steps, the unit of the paper's 1.5 M budget; a skill agent acts once per skill
of L env steps, so they are divided by L (and, for the callbacks, by ``n_envs``, because SB3
counts callback calls, one per vectorised step).

~520 lines: the run's one flow (plan, build, learn, save) with its resume and refill rules, kept
together so each rule sits beside the step it changes.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import clean_stale_tmp, deferred_interrupts, terminate_as_interrupt, writer_lock
from sb3_helios.common.machine import append_machine_record
from sb3_helios.common.validate import (
    check_datasets,
    check_device,
    check_env_kwargs,
    check_frequency,
    check_hyperparam_values,
    check_output_dir,
    check_seed,
    check_verbose,
)
from sb3_helios.data.minari_data import load_episodes
from sb3_helios.domains import DEFAULT_DOMAIN, DOMAINS, canonical_env_id
from sb3_helios.helios_sac.callbacks import SkillStatsCallback
from sb3_helios.methods import METHODS, get_method, prior_kind
from sb3_helios.priors import prior_record
from sb3_helios.training.callbacks import AtomicCheckpointCallback, SubtaskEvalCallback, make_logger
from sb3_helios.training.envs import (
    default_env_kwargs,
    env_dims,
    load_flat_prior,
    load_prior,
    make_vec_env,
    model_wrapper,
    skill_wrapper,
)
from sb3_helios.training.hyperparams import (
    ResolvedHyperparams,
    check_algo,
    check_env_id,
    check_hyperparam_keys,
    env_steps_to_calls,
    int_like,
    load_hyperparams,
    read_yaml,
    resolve_hyperparams,
)
from sb3_helios.training.run_folders import (
    CHECKPOINT_PREFIX,
    Snapshot,
    _dump_yaml,
    check_resume_matches,
    dataset_record,
    latest_run_dir,
    latest_snapshot,
    new_run_dir,
    read_run_args,
    run_end_missing,
    write_run_args,
)
from sb3_helios.training.zips import (
    atomic_save_model,
    atomic_save_replay_buffer,
    load_algorithm,
    load_replay_buffer_checked,
)

DEFAULT_EVAL_FREQ = 25_000
DEFAULT_EVAL_EPISODES = 5
#: How a continued run without its replay buffer refills it (:func:`defer_training_to_refill`).
REFILLS = ("policy", "warmup")


def check_refill(refill: str) -> None:
    if refill not in REFILLS:
        raise HeliosError(f"--refill must be one of {', '.join(REFILLS)}; got {refill!r}")


@dataclass
class TrainResult:
    """Where a run wrote its outputs and how far it got."""

    save_path: Path
    model_path: Path
    num_timesteps: int  # agent steps (skills for skill algos)
    env_steps: int  # env steps of the whole run
    horizon: int
    elapsed_s: float


def _skill_model_of(model: BaseAlgorithm) -> Any:
    skill_model = getattr(model, "skill_model", None)
    if skill_model is None:
        raise HeliosError("the loaded model has no skill model; is it a HeliosSAC zip?")
    return skill_model


@dataclass
class RunPlan:
    """Every input of a run, checked and resolved; making it writes nothing."""

    algo: str
    env_id: str
    save_path: Path | None  # None: a new <env>_<N> folder is made when the run starts
    hyperparams: dict[str, Any]  # as config.yml records them (env-step units, strings kept)
    resolved: ResolvedHyperparams
    env_kwargs: dict[str, Any]
    seed: int
    horizon: int
    remaining: int  # agent steps still to train
    eval_calls: int
    save_calls: int
    args_record: dict[str, Any]
    skill_model: Any | None  # for a fresh skill-algo model
    model: BaseAlgorithm | None  # loaded from -i or the resumed checkpoint
    replay_buffer: Path | None
    previous_eval: Path | None
    flat_prior: Any | None = None  # the FlatActionPrior of a fresh flat_prior model
    dataset: Any | None = None  # the episodes a fresh bc model is cloned from (read and checked by plan_run)


@dataclass(frozen=True)
class RunConfig:
    """The settings of one training run, as :func:`train` takes them (it documents each); :func:`plan_run` resolves them."""

    algo: str
    env_id: str = DOMAINS[DEFAULT_DOMAIN].env_id
    prior: str | os.PathLike | None = None
    n_timesteps: int | None = None
    seed: int | None = None
    config_file: str | os.PathLike | None = None
    hyperparams: Mapping[str, Any] | None = None
    eval_freq: int = DEFAULT_EVAL_FREQ
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    save_freq: int = -1
    log_folder: str | os.PathLike = "logs"
    trained_agent: str | os.PathLike | None = None
    device: str = "auto"
    env_kwargs: Mapping[str, Any] | None = None
    tasks: Sequence[str] | None = None
    save_replay_buffer: bool = False
    resume: bool = False
    verbose: int = 1
    dataset: Any | None = None
    # How the run goes, not what it is (not part of the plan):
    progress_bar: bool = False
    log_interval: int = -1
    refill: str = "policy"
    overlap: bool = False


def _dataset_example(env_id: str) -> str:
    """The env's default play data, for a hint (a placeholder for an env without one)."""
    from sb3_helios.domains import get_domain

    return get_domain(env_id).dataset_id or "your/dataset-v0"


def plan_run(config: RunConfig) -> RunPlan:
    """Check and resolve the settings of a run (:func:`train` documents them); raises HeliosError on bad input."""
    # Locals, because resuming replaces several with the run's own (args.yml).
    algo, env_id, prior, n_timesteps, seed = config.algo, config.env_id, config.prior, config.n_timesteps, config.seed
    config_file, hyperparams, log_folder = config.config_file, config.hyperparams, config.log_folder
    eval_freq, eval_episodes, save_freq = config.eval_freq, config.eval_episodes, config.save_freq
    trained_agent, device, env_kwargs, tasks = config.trained_agent, config.device, config.env_kwargs, config.tasks
    save_replay_buffer, resume, verbose, dataset = config.save_replay_buffer, config.resume, config.verbose, config.dataset
    check_algo(algo)
    check_env_id(env_id)
    # The shared validation path (sb3_helios.common.validate): before any file is read or made.
    check_output_dir(log_folder, "-f/--log-folder")
    device = check_device(device)
    seed = check_seed(seed)
    verbose = check_verbose(verbose)
    env_kwargs = check_env_kwargs(env_kwargs, env_id=env_id) if env_kwargs is not None else None
    eval_freq, save_freq = check_frequency(eval_freq, "--eval-freq"), check_frequency(save_freq, "--save-freq")
    save_path: Path | None = None
    snapshot: Snapshot | None = None
    saved: dict[str, Any] = {}
    if resume:
        if trained_agent is not None:
            raise HeliosError("--resume and -i exclude each other: -i starts a new run from a zip")
        save_path = latest_run_dir(log_folder, algo, env_id)
        if save_path is None:
            raise HeliosError(f"nothing to resume: no {env_id}_<N> run in {str(Path(log_folder) / algo)!r}")
        saved = read_run_args(save_path / env_id / "args.yml")  # its paths absolute again
        config = read_yaml(save_path / env_id / "config.yml", "run hyperparameters")
        if not isinstance(saved, dict) or not isinstance(config, dict):
            raise HeliosError(f"{str(save_path)!r} has damaged args.yml/config.yml; start a new run instead")
        snapshot = latest_snapshot(save_path, env_id, on_skip=lambda note: print(note, file=sys.stderr))
        if snapshot is None:
            raise HeliosError(
                f"{str(save_path)!r} has no checkpoint to resume from; train with --save-freq to write checkpoints"
            )
        # The run's own settings; only the budget may change (other settings given here are refused).
        check_resume_matches(save_path, saved, config, prior, seed, hyperparams, env_kwargs, tasks, dataset)
        prior, seed, dataset = saved.get("prior"), saved.get("seed"), saved.get("dataset")
        eval_freq, eval_episodes = saved.get("eval_freq", eval_freq), saved.get("eval_episodes", eval_episodes)
        save_freq, save_replay_buffer = saved.get("save_freq", save_freq), saved.get("save_replay_buffer", False)
        env_kwargs, tasks = saved.get("env_kwargs"), None
        check_hyperparam_keys(algo, config, "the run's config.yml")
        merged = dict(config)
    else:
        merged = load_hyperparams(algo, env_id, config_file, hyperparams)
    if n_timesteps is not None:
        merged["n_timesteps"] = n_timesteps
    check_hyperparam_values(merged)
    seed = int(np.random.default_rng().integers(2**31 - 1)) if seed is None else int(seed)
    resolved_env_kwargs = default_env_kwargs(tasks, env_kwargs, env_id)
    if eval_episodes < 1 and eval_freq > 0:
        raise HeliosError(f"--eval-episodes must be >= 1; got {eval_episodes}")

    # The skill model / action prior: the zip's when continuing one, else --prior's; a loaded bc
    # model is not cloned again.
    obs_dim, action_dim = env_dims(resolved_env_kwargs, env_id)
    start_from = snapshot.model_path if snapshot is not None else trained_agent
    model: BaseAlgorithm | None = None
    skill_model = flat_prior = None
    spec = get_method(algo)
    kind = prior_kind(algo)
    if start_from is not None:
        if prior is not None and trained_agent is not None and verbose >= 1 and kind is not None:
            print(f"note: -i {trained_agent} brings its own prior; --prior is not used")
        if dataset is not None and trained_agent is not None and verbose >= 1 and spec.needs_dataset:
            print(f"note: -i {trained_agent} continues a cloned policy; --dataset is not used")
        model = load_algorithm(algo, start_from, device=device)
        model_dims = (obs_dim, action_dim)  # (a sac or bc zip: SB3's load checks its spaces)
        if kind == "skill":
            skill_model = _skill_model_of(model)
            model_dims = (skill_model.obs_dim, skill_model.action_dim)
        elif kind == "flat":
            spec_dims = model.policy.flat_prior_spec  # type: ignore[attr-defined]
            model_dims = (int(spec_dims["obs_dim"]), int(spec_dims["action_dim"]))
        if model_dims != (obs_dim, action_dim):
            raise HeliosError(
                f"{str(start_from)!r} acts on {model_dims[0]}-D observations and {model_dims[1]}-D actions but "
                f"{env_id} has {obs_dim} and {action_dim}: continue it on the env it was trained on (--env), or start a new run"
            )
    elif kind == "skill":
        skill_model = load_prior(prior, algo, obs_dim, action_dim)
    elif kind == "flat":
        flat_prior = load_flat_prior(prior, obs_dim, action_dim, algo)
    elif spec.needs_dataset and dataset is None:
        raise HeliosError(
            f"--algo {algo} needs --dataset MINARI_ID_OR_DIR to clone the actor from (e.g. {_dataset_example(env_id)})"
        )
    elif spec.needs_dataset:
        check_datasets(dataset)  # each one of a list: a missing one is refused here, not after the run folder is made
    if kind is None and prior is not None and start_from is None:
        with_prior = ", ".join(name for name in METHODS if METHODS[name].prior is not None)
        raise HeliosError(f"--algo {algo} uses no prior; drop --prior (it is for {with_prior})")
    horizon = int(skill_model.horizon) if skill_model is not None else 1
    rh = resolve_hyperparams(merged, horizon)
    clone_from = dataset if model is None else None
    if spec.needs_dataset and clone_from is not None:
        # Read and checked once, here (checksums, content), so damaged data is refused before a run folder is made.
        clone_from = load_episodes(clone_from, rh.algo_kwargs.get("obs_key", "observation"), 1, obs_dim, action_dim)
    merged["n_timesteps"] = int_like(merged["n_timesteps"], "n_timesteps (-n)")
    # learn(reset_num_timesteps=False) counts on from the model's steps: --resume tops up to the
    # budget, -i trains the budget on top of the zip's steps (as RL Zoo's -i does).
    remaining = rh.total_timesteps - (snapshot.num_timesteps if snapshot is not None else 0)
    starts = rh.algo_kwargs.get("learning_starts")
    if start_from is None and isinstance(starts, int) and starts >= rh.total_timesteps:
        # SB3 trains once num_timesteps > learning_starts: this run would only collect its warm-up.
        print(f"warning: -n {merged['n_timesteps']} env steps ends within the warm-up (learning_starts: "
              f"{starts * horizon} env steps), so the saved model is never trained; pass a larger -n or "
              "-params learning_starts:<fewer env steps>", file=sys.stderr)  # fmt: skip
    eval_calls = env_steps_to_calls(int(eval_freq), horizon, rh.n_envs)
    save_calls = env_steps_to_calls(int(save_freq), horizon, rh.n_envs)
    if (
        snapshot is not None
        and remaining <= 0
        and not (
            resume
            and remaining == 0
            and run_end_missing(save_path, env_id, snapshot.num_timesteps, eval_calls, save_calls, rh.n_envs)
        )
    ):  # (a run stopped in its last step's callbacks or before its final save resumes with no steps left: its end is made)
        raise HeliosError(
            f"run {str(save_path)!r} is already at {snapshot.num_timesteps} of {rh.total_timesteps} agent steps "
            f"({merged['n_timesteps']} env steps); pass a larger -n to extend it"
        )
    if resume:
        args_record = dict(saved, n_timesteps=merged["n_timesteps"], agent_timesteps=rh.total_timesteps)
    else:
        args_record = {
            "algo": algo, "env": env_id, "prior": None if prior is None else prior_record(prior),
            "n_timesteps": merged["n_timesteps"], "agent_timesteps": rh.total_timesteps, "skill_horizon": horizon,
            "seed": seed, "eval_freq": int(eval_freq), "eval_episodes": int(eval_episodes),
            "save_freq": int(save_freq), "save_replay_buffer": bool(save_replay_buffer),
            "log_folder": str(Path(log_folder).resolve()),
            "config_file": None if config_file is None else str(Path(config_file).resolve()),
            "trained_agent": None if trained_agent is None else str(Path(trained_agent).resolve()), "device": device,
            "env_kwargs": resolved_env_kwargs,
            "dataset": dataset_record(dataset) if spec.needs_dataset and dataset is not None and start_from is None else None,
            **({"overlap": True} if config.overlap else {}),  # (only when on: the args.yml of exact runs are as before)
        }  # fmt: skip
    if snapshot is not None:
        buffer = snapshot.replay_buffer_path
    else:
        buffer = None if trained_agent is None else Path(trained_agent).parent / "replay_buffer.pkl"
    return RunPlan(
        algo=algo, env_id=env_id, save_path=save_path, hyperparams=merged, resolved=rh,
        env_kwargs=resolved_env_kwargs, seed=seed, horizon=horizon, remaining=remaining,
        eval_calls=eval_calls, save_calls=save_calls,
        args_record=args_record, skill_model=skill_model if model is None else None, model=model,
        replay_buffer=buffer if buffer is not None and buffer.is_file() else None,
        previous_eval=None if save_path is None else save_path / "evaluations.npz",
        flat_prior=flat_prior if model is None else None, dataset=clone_from,
    )  # fmt: skip


def train(
    algo: str,
    env_id: str = DOMAINS[DEFAULT_DOMAIN].env_id,
    prior: str | os.PathLike | None = None,
    n_timesteps: int | None = None,
    seed: int | None = None,
    config_file: str | os.PathLike | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    eval_freq: int = DEFAULT_EVAL_FREQ,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    save_freq: int = -1,
    log_folder: str | os.PathLike = "logs",
    progress_bar: bool = False,
    trained_agent: str | os.PathLike | None = None,
    device: str = "auto",
    env_kwargs: Mapping[str, Any] | None = None,
    tasks: Sequence[str] | None = None,
    save_replay_buffer: bool = False,
    resume: bool = False,
    verbose: int = 1,
    log_interval: int = -1,
    callback: BaseCallback | Sequence[BaseCallback] | None = None,
    dataset: Any | None = None,
    refill: str = "policy",
    overlap: bool = False,
) -> TrainResult:
    """Run one Phase II experiment in the RL Zoo layout; returns where it wrote.

    Step counts (``n_timesteps``, ``eval_freq``, ``save_freq``) are env steps (module docstring).

    :param prior: skill model (``skill_model.pt``) for helios / spirl / ssp; the action prior
        (``flat_prior.pt``) for flat_prior.
    :param hyperparams: ``-params`` overrides of the config entry.
    :param eval_freq: evaluate (deterministic, ``eval_episodes`` episodes, by the protocol of
        :mod:`sb3_helios.training.evaluation`) every this many env steps; <= 0 disables.
    :param save_freq: checkpoint every this many env steps; <= 0 disables.
    :param trained_agent: continue training this zip (``-i``) for ``n_timesteps`` more env
        steps, in a new run folder (with ``replay_buffer.pkl`` beside it, if there is one).
    :param tasks: the env's tasks (``--tasks``, for a domain with a task list: the kitchen's); they win over
        ``env_kwargs``' list.
    :param resume: continue the latest ``<env>_<N>`` run of ``algo`` from its newest snapshot
        (and replay buffer) to the run's budget, or ``n_timesteps`` if given; the other
        settings come from its ``args.yml`` and ``config.yml``.
    :param callback: extra SB3 callbacks (library use), run after the built-in ones.
    :param refill: how a continued run without its replay buffer refills it before training resumes
        (:func:`defer_training_to_refill`): ``"policy"`` acts with the current policy (the skill
        methods; bc's warm-up is its policy anyway), ``"warmup"`` as a new run's warm-up does.
    :param dataset: for bc: the Minari id or dataset directory (or a list of them) the actor is cloned from (not
        used by ``-i`` / ``resume``, whose zip holds the cloned policy).
    :param overlap: step the train env in a worker process while the gradient step runs
        (:mod:`sb3_helios.helios_sac.overlap`: the first action of each rollout comes from the
        policy one update earlier); False (default) is SB3's exact loop.
    """
    config = RunConfig(
        algo=algo,
        env_id=env_id,
        prior=prior,
        n_timesteps=n_timesteps,
        seed=seed,
        config_file=config_file,
        hyperparams=hyperparams,
        eval_freq=eval_freq,
        eval_episodes=eval_episodes,
        save_freq=save_freq,
        log_folder=log_folder,
        trained_agent=trained_agent,
        device=device,
        env_kwargs=env_kwargs,
        tasks=tasks,
        save_replay_buffer=save_replay_buffer,
        resume=resume,
        verbose=verbose,
        dataset=dataset,
        progress_bar=progress_bar,
        log_interval=log_interval,
        refill=refill,
        overlap=overlap,
    )
    return run_training(config, callback)


def run_training(config: RunConfig, callback: BaseCallback | Sequence[BaseCallback] | None = None) -> TrainResult:
    """Run one Phase II experiment of ``config`` (:func:`train` with its settings in one object), its run folder's one writer."""
    check_refill(config.refill)
    config = replace(config, env_id=canonical_env_id(config.env_id))  # ("module:Env-v0": its module imported)
    resumed = latest_run_dir(config.log_folder, config.algo, config.env_id) if config.resume else None
    if resumed is not None:  # locked before it is read: the plan is made from no other writer's unfinished work
        with writer_lock(resumed, "run folder"):
            return _learn_and_save(config, plan_run(config), resumed, callback)
    plan = plan_run(config)  # (refuses a --resume with no run to continue)
    save_path = new_run_dir(config.log_folder, config.algo, config.env_id)
    with writer_lock(save_path, "run folder"):
        return _learn_and_save(config, plan, save_path, callback)


def _learn_and_save(
    config: RunConfig, plan: RunPlan, save_path: Path, callback: BaseCallback | Sequence[BaseCallback] | None
) -> TrainResult:
    """Build the envs, the model and the callbacks of ``plan``, learn and save in ``save_path`` (a new run's is removed if
    it fails before training starts)."""
    algo, env_id, device, verbose, resume = config.algo, config.env_id, config.device, config.verbose, config.resume
    set_random_seed(plan.seed, using_cuda=torch.cuda.is_available())
    if plan.save_path is not None:  # a resumed run: the leftovers of its interrupted atomic writes go
        clean_stale_tmp(plan.save_path)
        clean_stale_tmp(plan.save_path / env_id)
    rh, model = plan.resolved, plan.model
    started = False
    train_env, evaluator = None, None
    try:
        # 1. Envs: Monitor inside the skill wrapper, so episode stats are env-level.
        spec = get_method(algo)
        if not spec.is_skill:
            wrap = None
        elif model is not None:
            wrap = model_wrapper(model)  # the latent map the loaded policy was trained with
        else:
            wrap = skill_wrapper(plan.skill_model, **rh.wrapper_kwargs)
        # --- overlap: the train env in worker processes ---
        from sb3_helios.helios_sac.overlap import enable_overlap, subproc_vec_env

        train_env = make_vec_env(plan.env_kwargs, rh.n_envs, plan.seed, wrap, monitor_dir=save_path, override_existing=not resume,
                                 vec_env_cls=subproc_vec_env if config.overlap else DummyVecEnv, env_id=env_id)  # fmt: skip

        # 2. The model: new, or loaded and given the new envs (and its replay buffer).
        if model is None:
            prior_artifact = plan.skill_model if spec.is_skill else plan.flat_prior
            model = spec.make_model(train_env, rh.policy, prior=prior_artifact, dataset=plan.dataset, verbose=verbose,
                                    seed=plan.seed, device=device, **rh.algo_kwargs)  # fmt: skip
        else:
            model.set_env(train_env, force_reset=True)
            if not resume:
                _apply_continuation_hyperparams(model, rh.algo_kwargs)
            model.set_random_seed(plan.seed)
            if plan.replay_buffer is not None:
                load_replay_buffer_checked(model, plan.replay_buffer)
                if verbose >= 1:
                    print(f"Loaded replay buffer {plan.replay_buffer}")
            else:
                warmup = defer_training_to_refill(model, rh.algo_kwargs, config.refill)
                if verbose >= 1 and warmup > 0:
                    source = "the policy's" if getattr(model, "policy_refill", False) else "warm-up"
                    print(f"No replay buffer to load: {warmup} steps of {source} actions refill it before training "
                          f"resumes (at {model.learning_starts} agent steps)")  # fmt: skip
        if config.overlap:
            enable_overlap(model)  # --- overlap ---
        model.set_logger(make_logger(save_path, verbose, continued=resume))

        # 3. The record of the run, then the callbacks.
        params_path = save_path / env_id
        params_path.mkdir(parents=True, exist_ok=True)
        write_run_args(plan.args_record, params_path / "args.yml")  # its paths relative to the file
        _dump_yaml(plan.hyperparams, params_path / "config.yml")
        append_machine_record(params_path, agent_steps=int(model.num_timesteps))  # where this part of the run is made
        # Env steps and subtasks per episode in the logs (HeliosSAC keeps the count in its zip).
        progress = SkillStatsCallback(stats_window_size=model._stats_window_size)
        callbacks: list[BaseCallback] = [progress]
        if plan.save_calls > 0:
            callbacks.append(AtomicCheckpointCallback(
                plan.save_calls, str(save_path), CHECKPOINT_PREFIX,
                save_replay_buffer=bool(plan.args_record.get("save_replay_buffer")),
            ))  # fmt: skip
        if plan.eval_calls > 0:
            evaluator = SubtaskEvalCallback(
                spec.load_family, plan.env_kwargs, save_path, previous=plan.previous_eval,
                n_eval_episodes=int(plan.args_record["eval_episodes"]), eval_freq=plan.eval_calls,
                deterministic=True, verbose=verbose, env_id=env_id,
            )  # fmt: skip
            callbacks.append(evaluator)

        if resume:
            # The run's schedule: a callback counts its calls from 0, so a run resumed at an agent step
            # between two grid points would evaluate and checkpoint off the grid (resume + k * freq).
            # One call = n_envs agent steps; the calls made before the interruption are counted in.
            for periodic in callbacks[1:]:
                periodic.n_calls = int(model.num_timesteps) // rh.n_envs
        if callback is not None:
            callbacks.extend([callback] if isinstance(callback, BaseCallback) else list(callback))

        # 4. Learn, then save (also on Ctrl-C or SIGTERM, as RL Zoo does on Ctrl-C).
        if verbose >= 1:
            unit = f"skills of L = {plan.horizon} env steps" if plan.horizon > 1 else "env steps"
            print(
                f"Training {algo} on {env_id} for {plan.remaining} {unit} (<= {plan.remaining * plan.horizon} env steps) -> {save_path}"
            )
        learn_kwargs: dict[str, Any] = {"callback": CallbackList(callbacks), "progress_bar": config.progress_bar}
        if config.log_interval > 0:
            learn_kwargs["log_interval"] = config.log_interval
        if plan.model is not None:
            learn_kwargs["reset_num_timesteps"] = False
        keep_buffer = bool(plan.args_record.get("save_replay_buffer"))
        start = time.perf_counter()
        started = True
        with terminate_as_interrupt():  # `kill` (SIGTERM) saves too, as in a benchmark's workers
            try:
                model.learn(plan.remaining, **learn_kwargs)
            except KeyboardInterrupt:
                # With its replay buffer always (README): `--resume` continues where it stopped, no refill.
                _save_final(model, save_path, env_id, True)
                print(f"Interrupted: saved {save_path / (env_id + '.zip')}; `--resume` continues", file=sys.stderr)
                raise
        elapsed = time.perf_counter() - start
        model_path = _save_final(model, save_path, env_id, keep_buffer)
    except BaseException:
        if not started and plan.save_path is None and save_path.is_dir():
            shutil.rmtree(save_path, ignore_errors=True)  # nothing trained yet: leave no empty run folder
        raise
    finally:
        if train_env is not None:
            train_env.close()
        if evaluator is not None:
            evaluator.close()  # (closed at the end of training; here after an interruption)
        if model is not None and getattr(model, "_logger", None) is not None:
            model.logger.close()  # progress.csv (and TensorBoard) closed: no unclosed-file warning
    if verbose >= 1:
        print(f"Saved {model_path} ({model.num_timesteps} agent steps, {progress.num_env_steps} env steps, {elapsed:.0f} s)")
    return TrainResult(save_path, model_path, int(model.num_timesteps), progress.num_env_steps, plan.horizon, elapsed)


#: Hyperparameters of the new run's config that ``-i`` applies to the loaded model (the rest,
#: network shapes, buffer size and gamma (also in the replay buffer), are fixed by the zip).
CONTINUATION_KEYS = ("learning_rate", "learning_starts", "batch_size", "tau", "train_freq", "gradient_steps",
                     "target_update_interval")  # fmt: skip


def defer_training_to_refill(model: BaseAlgorithm, algo_kwargs: Mapping[str, Any], refill: str = "policy") -> int:
    """Make a loaded model without its replay buffer collect a warm-up before it trains again; returns its length.

    SB3 trains once ``num_timesteps > learning_starts``, which a loaded model is already past, so
    it would fit its critic to a buffer of one transition, then a few. Instead the model first
    collects the config's ``learning_starts`` agent steps (at least one batch). ``refill="policy"``
    acts with the current policy (:class:`HeliosSAC`'s ``policy_refill``; SB3's SAC has no such
    option and keeps its uniform warm-up); ``"warmup"`` acts as a new run's warm-up does (the prior
    for the skill methods, the cloned policy for bc). A prior-sampled refill does ~0.7 of the 4
    subtasks where a 500 k-step policy does ~3.2, and training on it cost two evaluation dips in
    the 1 M extensions (``docs/results.md``).
    """
    check_refill(refill)
    if hasattr(model, "policy_refill"):
        model.policy_refill = refill == "policy"  # type: ignore[attr-defined]
    if model.num_timesteps <= 0 or not hasattr(model, "learning_starts"):
        return 0
    warmup = max(int(algo_kwargs.get("learning_starts", 0)), int(getattr(model, "batch_size", 1)))
    model.learning_starts = model.num_timesteps + warmup  # type: ignore[attr-defined]
    return warmup


def _apply_continuation_hyperparams(model: BaseAlgorithm, algo_kwargs: Mapping[str, Any]) -> None:
    for key in CONTINUATION_KEYS:
        if key in algo_kwargs:
            setattr(model, key, algo_kwargs[key])
    if "learning_rate" in algo_kwargs:
        model._setup_lr_schedule()
    if "train_freq" in algo_kwargs:
        model._convert_train_freq()  # type: ignore[attr-defined]


def _save_final(model: BaseAlgorithm, save_path: Path, env_id: str, save_replay_buffer: bool) -> Path:
    """The run's buffer and zip, a stop held until both are written (a buffer newer than its zip would resume inexactly)."""
    buffer_path = save_path / "replay_buffer.pkl"
    model_path = save_path / f"{env_id}.zip"
    with deferred_interrupts():
        if save_replay_buffer and getattr(model, "replay_buffer", None) is not None:
            atomic_save_replay_buffer(model, buffer_path)
        else:  # an interrupt's buffer would not match the newer zip: a later --resume must not load it
            buffer_path.unlink(missing_ok=True)
        atomic_save_model(model, model_path)
    return model_path
