"""``helios-sb3 train``: Phase II runs (HELIOS, SPIRL, SSP and the flat baselines) in the RL Zoo layout."""

from __future__ import annotations

import argparse

EPILOG = """\
Step counts (-n, --eval-freq, --save-freq, and n_timesteps / learning_starts in the config)
are ENV steps, the paper's unit (1.5M). A skill agent acts once per skill of L env steps
(L = the prior's horizon, 10 for the reference), so they are divided by L internally
(-n 1500000 = 150000 skills); SB3 counts callback calls, one per vectorised step, so the
periods are also divided by n_envs. Checkpoint names (rl_model_<N>_steps.zip) and the
timesteps of evaluations.npz count agent steps (skills), as SB3 does.

Output: <log-folder>/<algo>/<env>_<N>/ with <env>.zip, best_model.zip, evaluations.npz,
0.monitor.csv (env-level episodes), progress.csv, <env>/config.yml and <env>/args.yml.

Flat baselines (raw actions, no skill wrapper): flat_prior = FlatPriorSAC regularised
towards a single-step action prior (--prior flat_prior.pt from `helios-sb3 pretrain --config
flat_prior`); bc = SAC whose actor is first cloned from --dataset (bc_* config keys set the
cloning; -i / --resume continue the cloned policy without cloning again); sac = SB3 SAC.

examples:
  helios-sb3 train --algo helios --env FrankaKitchen-v1 --prior runs/prior/skill_model.pt -n 1500000 --seed 0
  helios-sb3 train --algo flat_prior --prior runs/flat/flat_prior.pt -n 1500000 --seed 0
  helios-sb3 train --algo bc --dataset helios/kitchen-scripted-v1 -n 1500000 --seed 0
  helios-sb3 train --algo sac -n 1500000 --save-freq 100000 --save-replay-buffer
  helios-sb3 train --algo helios --prior runs/prior/skill_model.pt --resume
  helios-sb3 train --algo helios --prior runs/prior/skill_model.pt --tasks "slide cabinet" "hinge cabinet" "top burner"
  helios-sb3 train --algo helios --env PointMaze_Large-v3 --prior runs/maze_prior/skill_model.pt -n 500000
  helios-sb3 train --algo sac --env Pendulum-v1 -n 20000   (any Gymnasium id: the generic domain)
"""


def _prior_artifacts() -> str:
    """The prior artifact of each method that needs one, from the registry (``skill_model.pt (required for helios/...)``)."""
    from sb3_helios.methods import METHODS, PRIORS

    users: dict[str, list[str]] = {}
    for name, spec in METHODS.items():
        if spec.prior is not None:
            users.setdefault(PRIORS[spec.prior].artifact, []).append(name)
    return " or ".join(f"{artifact} (required for {'/'.join(names)})" for artifact, names in users.items())


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Kept light: every helios-sb3 call builds this parser, sb3_helios.train (torch, SB3) loads in run();
    # the registries it lists import no torch. Defaults of None leave the library's defaults in charge.
    from sb3_helios.domains import default_domain, registered_env_ids
    from sb3_helios.methods import method_names

    skill, flat = ", ".join(method_names("skill")), ", ".join(method_names("flat"))
    domain = default_domain()
    envs = ", ".join(f"{env_id} (default)" if env_id == domain.env_id else env_id for env_id in registered_env_ids())
    tasks = " ".join(repr(t) if " " in t else t for t in domain.task_names()) if domain.task_key else "none"
    parser = subparsers.add_parser(
        "train",
        help=f"Phase II: RL in skill space with the pretrained prior (or a flat baseline: {flat})",
        description=f"Train {skill} (HeliosSAC in the skill space of a pretrained prior) or a flat "
        f"baseline ({flat}) on {', '.join(registered_env_ids())} or any Gymnasium env, with "
        "hyperparameters from zoo_configs/<algo>.yml (RL Zoo format, keyed by env id; an env without an entry "
        f"starts from the default domain's, {domain.env_id}).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    # Checked by the library (one-line HeliosError listing the valid ones), not by argparse choices.
    parser.add_argument(
        "--algo",
        required=True,
        metavar="{" + ",".join(method_names()) + "}",
        help=f"method: {skill} (skill space) or {flat} (flat)",
    )
    parser.add_argument(
        "--env", default=None,
        help=f"environment id: {envs}, or any Gymnasium id ('module:Env-v0' imports the module that registers it)",
    )  # fmt: skip
    parser.add_argument(
        "--prior", default=None,
        help=f"from `helios-sb3 pretrain`: {_prior_artifacts()}",
    )  # fmt: skip
    parser.add_argument(
        "--dataset", nargs="+", default=None, metavar="DATASET",
        help="bc: Minari dataset id(s) or directories to clone the actor from (several: their episodes concatenated)",
    )  # fmt: skip
    parser.add_argument(
        "-n", "--n-timesteps", default=None, metavar="ENV_STEPS",
        help="budget in ENV steps (default: n_timesteps of the config); divided by the skill horizon L",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: drawn and saved in args.yml)")
    parser.add_argument(
        "-conf", "--conf-file", default=None, help="hyperparameter YAML keyed by env id (default zoo_configs/<algo>.yml)"
    )
    parser.add_argument(
        "--eval-freq", type=int, default=None, metavar="ENV_STEPS",
        help="evaluate every this many ENV steps (default 25000; <= 0 disables)",
    )  # fmt: skip
    parser.add_argument("--eval-episodes", type=int, default=None, help="episodes per evaluation, deterministic (default 5)")
    parser.add_argument(
        "--save-freq", type=int, default=None, metavar="ENV_STEPS", help="checkpoint every this many ENV steps (default: off)"
    )
    parser.add_argument("-f", "--log-folder", default="logs", help="root of the run folders (default logs)")
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE",
        help="override config entries, e.g. -params learning_starts:1000 batch_size:64",
    )  # fmt: skip
    parser.add_argument("-P", "--progress", action="store_true", help="show a progress bar (tqdm + rich)")
    parser.add_argument(
        "-i", "--trained-agent", default=None, help="continue training this zip for -n more env steps, in a new run folder"
    )
    parser.add_argument("--device", default="auto", help="torch device for the agent: auto, cpu, cuda (default auto)")
    parser.add_argument(
        "--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE",
        help="env kwargs, e.g. max_episode_steps:280 terminate_on_tasks_completed:False (the kitchen's)",
    )  # fmt: skip
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        help=f"the env's tasks, for an env with a task list (default on {domain.env_id}: {tasks})",
    )
    parser.add_argument(
        "--overlap",
        action="store_true",
        help="step the env in a worker process while the gradient step runs (the policy that picks "
        "each rollout's first action lags one update; pays only with a free core; docs/design.md)",
    )
    parser.add_argument(
        "--save-replay-buffer",
        action="store_true",
        help="save the replay buffer with checkpoints and the final model "
        "(an interrupted run, Ctrl-C or SIGTERM, always saves it with its zip)",
    )
    parser.add_argument(
        "--resume", action="store_true",
        help="continue the latest <env>_<N> run of --algo from its newest checkpoint (and replay buffer) to its budget; "
        "on its own evaluation and checkpoint grid; its args.yml/config.yml apply, only -n (a new budget), --device, -P "
        "and --verbose are taken from this call (another --prior, --seed, -params, --env-kwargs, --tasks or --dataset "
        "is refused)",
    )  # fmt: skip
    parser.add_argument(
        "--num-threads", type=int, default=1,
        help="torch CPU threads (default 1: the networks are small and the decoder runs on batches of one, "
        "where more threads only add overhead, badly so on shared cores; -1 keeps torch's default)",
    )  # fmt: skip
    parser.add_argument(
        "--refill", default="policy", metavar="{policy,warmup}",  # checked by the library, as --algo
        help="a continued run without its replay buffer refills it first (learning_starts steps) with the current "
        "policy's actions (default) or with a new run's warm-up actions (the prior for the skill methods)",
    )  # fmt: skip
    parser.add_argument("--log-interval", type=int, default=-1, help="episodes between log dumps (default: SB3's)")
    parser.add_argument("--verbose", type=int, default=1, help="0: quiet, 1: training logs (default 1), 2: debug")
    return parser


def run(args: argparse.Namespace) -> int:
    from sb3_helios.common.validate import check_num_threads
    from sb3_helios.data.minari_data import dataset_arg
    from sb3_helios.domains import default_domain
    from sb3_helios.training.experiment import train
    from sb3_helios.training.hyperparams import int_like, parse_key_values

    if check_num_threads(args.num_threads) > 0:
        import torch

        torch.set_num_threads(args.num_threads)
    n_timesteps = None if args.n_timesteps is None else int_like(args.n_timesteps, "-n")
    periods = {key: value for key, value in (("eval_freq", args.eval_freq), ("eval_episodes", args.eval_episodes),
                                              ("save_freq", args.save_freq)) if value is not None}  # fmt: skip
    train(
        algo=args.algo,
        env_id=args.env or default_domain().env_id,
        prior=args.prior,
        n_timesteps=n_timesteps,
        seed=args.seed,
        config_file=args.conf_file,
        hyperparams=parse_key_values(args.hyperparams, "-params"),
        **periods,
        log_folder=args.log_folder,
        progress_bar=args.progress,
        trained_agent=args.trained_agent,
        device=args.device,
        env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
        tasks=args.tasks,
        save_replay_buffer=args.save_replay_buffer,
        resume=args.resume,
        verbose=args.verbose,
        log_interval=args.log_interval,
        dataset=dataset_arg(args.dataset),
        refill=args.refill,
        overlap=args.overlap,
    )
    return 0
