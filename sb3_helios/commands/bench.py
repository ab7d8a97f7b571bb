"""``helios-sb3 bench``: the learning benchmark, methods x seeds x env-step budget, one evaluation protocol."""

from __future__ import annotations

import argparse
import textwrap
from typing import Any

EXAMPLES = """\
examples:
  helios-sb3 bench                                     # the paper's protocol: {protocol}
  helios-sb3 bench --methods helios spirl --seeds 0 1 2 -n 500000 --workers 4
  helios-sb3 bench --env PointMaze_Large-v3 --methods helios spirl sac --seeds 0 1 2 -n 300000
  helios-sb3 bench --prior-helios runs/skills/skill_model.pt --methods helios
  helios-sb3 bench --out bench/results/zero_shot --tasks microwave kettle "bottom burner" "light switch" \\
      --eval-tasks "slide cabinet" "hinge cabinet" "top burner" --methods helios spirl
  helios-sb3 bench --backend ray --ray-address auto --ray-num-cpus 2 --out /shared/bench   # a Ray cluster
  helios-sb3 bench --backend slurm --slurm-partition cpu --slurm-time 720 --out /shared/bench   # one Slurm job per run
  helios-sb3 bench -n 2000 --eval-freq 500 --eval-episodes 2 --pretrain-epochs 1 \\
      --pretrain-params optim.steps_per_epoch:5 -params learning_starts:200 bc.bc_epochs:1   # a smoke test
"""


def _epilog(defaults: dict[str, Any]) -> str:
    """The help's epilog, from the registries (priors, methods, domains) and the library's defaults."""
    from sb3_helios.benchmark.settings import bench_domain, prior_flag
    from sb3_helios.domains import DOMAINS
    from sb3_helios.methods import METHODS, PRIORS

    domain = bench_domain(defaults["env_id"])
    priors = []
    for name in PRIORS:
        users = [m for m, spec in METHODS.items() if spec.prior == name]
        config = domain.prior_configs.get(name)
        priors.append(f"the {name} prior ({'config ' + config + '; ' if config else ''}for {', '.join(users) or 'none'})")
    flags = " / ".join(prior_flag(name) for name in PRIORS)
    data = "; ".join(f"{d.env_id}: {d.dataset_id}" for d in DOMAINS.values() if d.dataset_id)
    protocol = (f"{len(defaults['methods'])} methods x {len(defaults['seeds'])} seeds x {defaults['n_timesteps']:,} "
                f"env steps on {defaults['env_id']}")  # fmt: skip
    first = textwrap.fill(
        f"Pretraining is part of the run, with the env's config of each prior (on {domain.env_id}: {', '.join(priors)}): "
        f"each is pretrained once, seed 0, in OUT/priors/, unless given ({flags}). The play data is --dataset (default: "
        f"the env's, collected if missing: {data}). Each run evaluates the deterministic and the stochastic policy every "
        "--eval-freq env steps (and before training) for --eval-episodes episodes each.",
        width=96,
        break_on_hyphens=False,
    )
    return f"""\
{first}

Resumable: calling it again skips finished runs (their final zip holds the budget), resumes
interrupted ones from their newest checkpoint (every --checkpoint-freq env steps, or the zip
saved on Ctrl-C) and rebuilds the report. The settings results depend on (env, dataset, tasks,
evaluation, hyperparameters, pretraining) are kept in OUT/bench.yml and must be repeated.

Backends (--backend; docs/scale_out.md): local runs --workers processes here; ray runs each
run as a Ray task (pip install -e ".[ray]"); slurm submits each run as a Slurm job through
submitit (pip install -e ".[slurm]"), requeued and resumed from its snapshot on timeout or
preemption. On ray and slurm the bench folder must be on storage every node sees.

Output in OUT: evaluations.csv (every evaluation point), learning_curves.png, results.md (final
numbers, beside the paper's on its env), phase1/ (each prior's metrics and the loss / DPM-cluster
curves), logs/ (one log per pretraining and run), runs/<method>/seed_<k>/ (RL Zoo run folders).

{EXAMPLES.format(protocol=protocol)}"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Built on every helios-sb3 call: the registries are light and the settings module's import is cheap once
    # sb3_helios is loaded; the runs' libraries load in run(). Every default is the library's (BenchConfig).
    from sb3_helios.benchmark.settings import bench_defaults, bench_domain, prior_flag
    from sb3_helios.domains import registered_env_ids
    from sb3_helios.methods import METHODS, PRIORS

    defaults = bench_defaults()
    methods, domain = defaults["methods"], bench_domain(defaults["env_id"])
    parser = subparsers.add_parser(
        "bench",
        help=f"the learning benchmark: every method x seeds on an env (default {domain.env_id}), curves and a results table",
        description=f"Pretrain the priors, train {' / '.join(methods)} for several seeds in parallel worker "
        "processes, evaluate all with the same protocol, and write evaluations.csv, learning_curves.png and "
        "results.md.",
        epilog=_epilog(defaults),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--env",
        default=defaults["env_id"],
        metavar="ENV_ID",  # checked by the library
        help=f"the env (default {defaults['env_id']}; registered: {', '.join(registered_env_ids())}; any Gymnasium id "
        "with flat observations and Box actions works too)",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(methods),
        metavar="METHOD",
        help=f"methods to run (default all: {' '.join(methods)})",
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=list(defaults["seeds"]),
        help=f"training seeds (default {' '.join(map(str, defaults['seeds']))})",
    )  # fmt: skip
    parser.add_argument(
        "-n", "--n-timesteps", default=defaults["n_timesteps"], metavar="ENV_STEPS",
        help=f"env-step budget per run (default {defaults['n_timesteps']:,})",
    )  # fmt: skip
    parser.add_argument(
        "--dataset",
        nargs="+",
        default=None,
        metavar="DATASET",
        help="Minari id(s) or directories for the pretraining and BC; several are used as one (their episodes "
        f"concatenated) (default: the env's play data, collected if missing; {domain.env_id}: {domain.dataset_id})",
    )
    parser.add_argument("--out", default=defaults["out"], help=f"bench folder (default {defaults['out']})")
    parser.add_argument(
        "--workers",
        type=int,
        default=defaults["workers"],
        help=f"parallel worker processes (default {defaults['workers']}); with --backend ray, runs at a time on a "
        "local Ray instance",
    )
    parser.add_argument(
        "--backend",
        default=defaults["backend"],
        metavar="{local,ray,slurm}",  # checked by the library
        help=f"where the runs execute: local worker processes, Ray tasks, Slurm jobs (default {defaults['backend']})",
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
        "--pretrain-epochs", type=int, default=defaults["pretrain_epochs"],
        help="epochs of each pretraining (default: each config's)",
    )  # fmt: skip
    parser.add_argument(
        "--pretrain-params", nargs="+", default=None, metavar="[PRIOR.]SECTION.KEY:VALUE",
        help="pretraining config overrides for every prior (optim.batch_size:64) or one (helios.dpm.gamma0:2)",
    )  # fmt: skip
    for name, spec in PRIORS.items():  # --prior-helios, --prior-spirl, --prior-flat: one per registered prior
        users = ", ".join(m for m, method in METHODS.items() if method.prior == name)
        artifact = spec.artifact.rsplit(".", 1)
        parser.add_argument(
            prior_flag(name), dest=f"prior_{name}", default=None, metavar=f"{artifact[0].upper()}.{artifact[-1]}",
            help=f"use this {name} prior instead of pretraining it ({users or 'no method'})",
        )  # fmt: skip
    parser.add_argument(
        "--eval-freq", type=int, default=defaults["eval_freq"], metavar="ENV_STEPS",
        help=f"env steps between evaluations (default {defaults['eval_freq']})",
    )  # fmt: skip
    parser.add_argument(
        "--eval-episodes", type=int, default=defaults["eval_episodes"],
        help=f"episodes per evaluation and mode (default {defaults['eval_episodes']})",
    )  # fmt: skip
    tasks = " ".join(repr(t) if " " in t else t for t in domain.task_names()) if domain.task_key else "none"
    parser.add_argument(
        "--tasks", nargs="+", default=None,
        help=f"training tasks, for an env with a task list (default: the env's; {domain.env_id}: {tasks})",
    )  # fmt: skip
    parser.add_argument("--eval-tasks", nargs="+", default=None, help="evaluate on these tasks instead (zero-shot transfer)")
    env_defaults = " ".join(f"{k}:{v}" for k, v in domain.default_env_kwargs.items() if k != domain.task_key)
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=None,
        metavar="KEY:VALUE",
        help=f"env kwargs over the env's defaults ({domain.env_id}: {env_defaults or 'none'})",
    )
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, metavar="[METHOD.]KEY:VALUE",
        help="zoo-config overrides for every method (batch_size:64) or one (bc.bc_epochs:10)",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=defaults["checkpoint_freq"],
        metavar="ENV_STEPS",
        help=f"env steps between checkpoints, what an interrupted run resumes from (default {defaults['checkpoint_freq']})",
    )
    parser.add_argument(
        "--no-replay-buffer",
        action="store_true",
        help="do not save replay buffers with checkpoints (a resumed run refills an empty buffer "
        "with learning_starts steps before it trains; see --refill)",
    )
    parser.add_argument(
        "--refill",
        default=defaults["refill"],
        metavar="{policy,warmup}",  # checked by the library
        help="an extended run without its replay buffer refills it with the current policy's actions "
        f"or with a new run's warm-up actions (the prior for the skill methods) (default {defaults['refill']})",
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
    parser.add_argument(
        "--device", default=defaults["device"],
        help=f"torch device of the runs: auto, cpu, cuda (default {defaults['device']})",
    )  # fmt: skip
    parser.add_argument(
        "--num-threads", type=int, default=defaults["num_threads"],
        help=f"torch CPU threads per worker (default {defaults['num_threads']}; -1: torch's default)",
    )  # fmt: skip
    parser.add_argument(
        "--final-episodes", type=int, default=defaults["final_episodes"],
        help="once every run has finished, each final model plays this many held-out episodes per policy mode, on "
        f"seeds no curve point used (final_evaluations.csv; default {defaults['final_episodes']}; 0: none)",
    )  # fmt: skip
    parser.add_argument("--report-only", action="store_true", help="rebuild the report from the runs on disk; train nothing")
    parser.add_argument(
        "--verbose", type=int, default=defaults["verbose"], help=f"0: quiet, 1: progress (default {defaults['verbose']})"
    )
    return parser


def run(args: argparse.Namespace) -> int:
    from sb3_helios.benchmark import parse_method_params, parse_pretrain_params, run_learning_benchmark
    from sb3_helios.data.minari_data import dataset_arg
    from sb3_helios.methods import PRIORS
    from sb3_helios.training.hyperparams import int_like, parse_key_values

    options = backend_options(args)
    priors = {name: getattr(args, f"prior_{name}", None) for name in PRIORS}
    result = run_learning_benchmark(
        out_dir=args.out,
        env_id=args.env,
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
        final_episodes=args.final_episodes,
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
