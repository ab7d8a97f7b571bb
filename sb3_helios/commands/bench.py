"""``helios-sb3 bench``: the learning benchmark, methods x seeds x env-step budget, one evaluation protocol."""

from __future__ import annotations

import argparse

from sb3_helios.methods import method_names

METHODS = method_names()

EPILOG = """\
Pretraining is part of the run: the helios prior (config kitchen), the spirl prior (config
spirl; also the skill space of ssp) and the flat action prior (config flat_prior) are each
pretrained once, seed 0, in OUT/priors/, unless given (--prior-helios / --prior-spirl /
--prior-flat). Each run evaluates the deterministic and the stochastic policy every
--eval-freq env steps (and before training) for --eval-episodes episodes each.

Resumable: calling it again skips finished runs (their final zip holds the budget), resumes
interrupted ones from their newest checkpoint (every --checkpoint-freq env steps, or the zip
saved on Ctrl-C) and rebuilds the report. The settings results depend on (dataset, tasks,
evaluation, hyperparameters, pretraining) are kept in OUT/bench.yml and must be repeated.

Backends (--backend; docs/scale_out.md): local runs --workers processes here; ray runs each
run as a Ray task (pip install -e ".[ray]"); slurm submits each run as a Slurm job through
submitit (pip install -e ".[slurm]"), requeued and resumed from its snapshot on timeout or
preemption. On ray and slurm the bench folder must be on storage every node sees.

Output in OUT: evaluations.csv (every evaluation point), learning_curves.png, results.md (final
numbers beside the paper's), phase1/ (each prior's metrics and the loss / DPM-cluster curves),
logs/ (one log per pretraining and run), runs/<method>/seed_<k>/ (RL Zoo run folders).

examples:
  helios-sb3 bench                                     # the paper's protocol: 6 methods x 5 seeds x 1.5M env steps
  helios-sb3 bench --methods helios spirl --seeds 0 1 2 -n 500000 --workers 4
  helios-sb3 bench --prior-helios runs/skills/skill_model.pt --methods helios
  helios-sb3 bench --out bench/results/zero_shot --tasks microwave kettle "bottom burner" "light switch" \\
      --eval-tasks "slide cabinet" "hinge cabinet" "top burner" --methods helios spirl
  helios-sb3 bench --backend ray --ray-address auto --ray-num-cpus 2 --out /shared/bench   # a Ray cluster
  helios-sb3 bench --backend slurm --slurm-partition cpu --slurm-time 720 --out /shared/bench   # one Slurm job per run
  helios-sb3 bench -n 2000 --eval-freq 500 --eval-episodes 2 --pretrain-epochs 1 \\
      --pretrain-params optim.steps_per_epoch:5 -params learning_starts:200 bc.bc_epochs:1   # a smoke test
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Kept light: every helios-sb3 call builds this parser; the library loads in run().
    parser = subparsers.add_parser(
        "bench",
        help="the learning benchmark: every method x seeds on FrankaKitchen-v1, curves and a results table",
        description="Pretrain the priors, train helios / spirl / ssp / flat_prior / bc / sac for several seeds in "
        "parallel worker processes, evaluate all with the same protocol, and write evaluations.csv, "
        "learning_curves.png and results.md.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(METHODS),
        metavar="METHOD",
        help=f"methods to run (default all: {' '.join(METHODS)})",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], help="training seeds (default 0 1 2 3 4)")
    parser.add_argument(
        "-n", "--n-timesteps", default="1.5e6", metavar="ENV_STEPS", help="env-step budget per run (default 1.5e6)"
    )
    parser.add_argument(
        "--dataset",
        nargs="+",
        default="helios/kitchen-scripted-v2",
        metavar="DATASET",
        help="Minari id(s) or directories for the pretraining and BC; several are used as one (their episodes "
        "concatenated) (default helios/kitchen-scripted-v2, collected if missing)",
    )
    parser.add_argument("--out", default=None, help="bench folder (default runs/bench, the library's DEFAULT_OUT)")
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="parallel worker processes (default 2); with --backend ray, runs at a time on a local Ray instance",
    )
    parser.add_argument(
        "--backend",
        default="local",
        metavar="{local,ray,slurm}",  # checked by the library
        help="where the runs execute: local worker processes (default), Ray tasks, Slurm jobs",
    )
    ray = parser.add_argument_group("--backend ray")
    ray.add_argument(
        "--ray-address", default=None, help="a running Ray cluster (auto, ray://HOST:10001); default: a local instance"
    )
    ray.add_argument("--ray-num-cpus", type=float, default=None, help="CPUs per run (default 1)")
    ray.add_argument("--ray-num-gpus", type=float, default=None, help="GPUs per run (default 0)")
    slurm = parser.add_argument_group("--backend slurm")
    slurm.add_argument("--slurm-partition", default=None, help="Slurm partition (default: the cluster's)")
    slurm.add_argument(
        "--slurm-time",
        type=int,
        default=None,
        metavar="MINUTES",
        help="time limit per job (default 1440); a run that reaches it is saved and requeued",
    )
    slurm.add_argument("--slurm-cpus-per-task", type=int, default=None, help="CPUs per job (default 1)")
    slurm.add_argument("--slurm-gpus-per-node", type=int, default=None, help="GPUs per job (default 0)")
    slurm.add_argument("--slurm-mem-gb", type=float, default=None, help="memory per job in GB (default: the cluster's)")
    slurm.add_argument(
        "--slurm-cluster",
        default=None,
        metavar="{slurm,local}",
        help="slurm (default) or local: submitit's local executor, the same jobs on this machine",
    )
    slurm.add_argument(
        "--slurm-max-timeouts",
        type=int,
        default=None,
        help="requeues of a job that reaches --slurm-time (default 3; preemptions are not counted)",
    )
    slurm.add_argument(
        "--slurm-params",
        nargs="+",
        default=None,
        metavar="KEY:VALUE",
        help="other Slurm parameters of submitit (qos:high account:rl constraint:avx2 ...)",
    )
    parser.add_argument(
        "--pretrain-epochs", type=int, default=None, help="epochs of each pretraining (default: the configs' 100)"
    )
    parser.add_argument(
        "--pretrain-params", nargs="+", default=None, metavar="[PRIOR.]SECTION.KEY:VALUE",
        help="pretraining config overrides for every prior (optim.batch_size:64) or one (helios.dpm.gamma0:2)",
    )  # fmt: skip
    parser.add_argument(
        "--prior-helios", default=None, metavar="SKILL_MODEL.pt", help="use this helios prior (no pretraining)"
    )
    parser.add_argument("--prior-spirl", default=None, metavar="SKILL_MODEL.pt", help="use this spirl prior (spirl and ssp)")
    parser.add_argument("--prior-flat", default=None, metavar="FLAT_PRIOR.pt", help="use this flat action prior (flat_prior)")
    parser.add_argument(
        "--eval-freq", type=int, default=25_000, metavar="ENV_STEPS", help="env steps between evaluations (default 25000)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation and mode (default 10)")
    parser.add_argument(
        "--tasks", nargs="+", default=None, help="training tasks (default: microwave kettle 'bottom burner' 'light switch')"
    )
    parser.add_argument("--eval-tasks", nargs="+", default=None, help="evaluate on these tasks instead (zero-shot transfer)")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=None,
        metavar="KEY:VALUE",
        help="kitchen kwargs (default max_episode_steps:280, the env's own and the paper's episode length)",
    )
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, metavar="[METHOD.]KEY:VALUE",
        help="zoo-config overrides for every method (batch_size:64) or one (bc.bc_epochs:10)",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=100_000,
        metavar="ENV_STEPS",
        help="env steps between checkpoints, what an interrupted run resumes from (default 100000)",
    )
    parser.add_argument(
        "--no-replay-buffer",
        action="store_true",
        help="do not save replay buffers with checkpoints (a resumed run refills an empty buffer "
        "with learning_starts steps before it trains; see --refill)",
    )
    parser.add_argument(
        "--refill",
        default="policy",
        metavar="{policy,warmup}",  # checked by the library
        help="an extended run without its replay buffer refills it with the current policy's actions "
        "(default) or with a new run's warm-up actions (the prior for the skill methods)",
    )
    parser.add_argument(
        "--overlap",
        action="store_true",
        help="step each run's env in a worker process while its gradient step runs (train --overlap; the first "
        "action of each rollout comes from the policy one update earlier)",
    )
    parser.add_argument(
        "--keep-replay-buffers",
        action="store_true",
        help="keep each finished run's final replay buffer (~0.5 GB each): a larger -n then extends it exactly",
    )
    parser.add_argument("--keep-checkpoints", action="store_true", help="keep the intermediate checkpoints of finished runs")
    parser.add_argument("--device", default="auto", help="torch device of the runs: auto, cpu, cuda (default auto)")
    parser.add_argument(
        "--num-threads", type=int, default=1, help="torch CPU threads per worker (default 1; -1: torch's default)"
    )
    parser.add_argument("--report-only", action="store_true", help="rebuild the report from the runs on disk; train nothing")
    parser.add_argument("--verbose", type=int, default=1, help="0: quiet, 1: progress (default 1)")
    return parser


def run(args: argparse.Namespace) -> int:
    from sb3_helios.benchmark import DEFAULT_OUT, parse_method_params, parse_pretrain_params, run_learning_benchmark
    from sb3_helios.data.minari_data import dataset_arg
    from sb3_helios.train import int_like, parse_key_values

    options = backend_options(args)
    priors = {"helios": args.prior_helios, "spirl": args.prior_spirl, "flat_prior": args.prior_flat}
    result = run_learning_benchmark(
        out_dir=DEFAULT_OUT if args.out is None else args.out,
        methods=args.methods,
        seeds=args.seeds,
        n_timesteps=int_like(args.n_timesteps, "-n"),
        dataset=dataset_arg(args.dataset),
        workers=args.workers,
        pretrain_epochs=args.pretrain_epochs,
        pretrain_overrides=parse_pretrain_params(args.pretrain_params),
        priors={k: v for k, v in priors.items() if v is not None},
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        tasks=args.tasks,
        eval_tasks=args.eval_tasks,
        env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
        hyperparams=parse_method_params(args.hyperparams, args.methods),
        checkpoint_freq=args.checkpoint_freq,
        save_replay_buffer=not args.no_replay_buffer,
        keep_replay_buffers=args.keep_replay_buffers,
        keep_checkpoints=args.keep_checkpoints,
        device=args.device,
        num_threads=args.num_threads,
        report_only=args.report_only,
        verbose=args.verbose,
        refill=args.refill,
        overlap=args.overlap,
        backend=args.backend,
        backend_options=options,
    )
    print(f"results: {result.results_md}\ncurves: {result.learning_curves}\nevaluations: {result.evaluations_csv}")
    for outcome in result.failed:
        print(f"{outcome.status}: {outcome.method} seed {outcome.seed}: {outcome.error} (log {outcome.log_path})")
    return 1 if result.failed else 0


def backend_options(args: argparse.Namespace) -> dict[str, object]:
    """The ``--ray-*`` / ``--slurm-*`` options given, as the chosen backend's keyword arguments (others refused)."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.train import parse_key_values

    given = {k: v for k, v in vars(args).items() if k.startswith(("ray_", "slurm_")) and v is not None}
    foreign = sorted(k for k in given if not k.startswith(f"{args.backend}_"))
    if foreign:
        flags = ", ".join("--" + k.replace("_", "-") for k in foreign)
        owner = foreign[0].split("_")[0]
        raise HeliosError(f"{flags}: an option of --backend {owner}, but this call runs --backend {args.backend}")
    options = {k.split("_", 1)[1]: v for k, v in given.items()}
    if "params" in options:
        options["params"] = parse_key_values(options["params"], "--slurm-params")
    return options
