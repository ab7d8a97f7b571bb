"""``helios-sb3 evaluate``: subtasks, success rate and DPM skill usage of a trained agent."""

from __future__ import annotations

import argparse

#: The protocol's first evaluation seed, :data:`sb3_helios.training.evaluation.EVAL_SEED` (written out to keep
#: this parser light; tests/test_evaluate.py checks that they agree).
EVAL_SEED = 1_000_000

EPILOG = """\
The kind of model (HeliosSAC in skill space, FlatPriorSAC or SAC on raw actions; a BC +
fine-tune zip is a SAC zip) is read from the zip. Tasks and
episode length default to those of the training run (<run>/<env>/args.yml), else to the
default kitchen tasks and 280 steps. Episode i is seeded SEED + i.

examples:
  helios-sb3 evaluate logs/helios/FrankaKitchen-v1_1/best_model.zip --episodes 20 --json eval.json
  helios-sb3 evaluate logs/sac/FrankaKitchen-v1_1/FrankaKitchen-v1.zip --stochastic
  MUJOCO_GL=egl helios-sb3 evaluate model.zip --episodes 0 --video rollout.mp4
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Kept light: every helios-sb3 call builds this parser; the library loads in run().
    parser = subparsers.add_parser(
        "evaluate",
        help="evaluate a trained agent: subtasks, success rate, skill usage (+ video)",
        description="Run episodes of a HeliosSAC, FlatPriorSAC or SAC zip on FrankaKitchen-v1 and report the subtasks completed "
        "(mean / std), the success rate (all tasks done) and, for skill models, how often each DPM component "
        "was chosen (with a pie chart).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("model", help="a model zip written by `helios-sb3 train` (<env>.zip, best_model.zip, a checkpoint)")
    parser.add_argument(
        "--episodes", type=int, default=10, help="evaluation episodes (default 10; 0 with --video: video only)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=EVAL_SEED,
        help=f"seed of the first episode (default {EVAL_SEED:,}: the episodes of train's and bench's evaluations)",
    )
    parser.add_argument("--tasks", nargs="+", default=None, help="kitchen tasks (default: the training run's)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--deterministic", dest="deterministic", action="store_true", default=True, help="mean actions (default)"
    )
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", help="sample actions from the policy")
    parser.add_argument(
        "--json", default=None, metavar="OUT.json", help="write the report as JSON (the pie chart goes beside it)"
    )
    parser.add_argument(
        "--video", default=None, metavar="OUT.mp4", help="render one episode (needs a MuJoCo GL backend: egl / osmesa)"
    )
    parser.add_argument(
        "--algo",
        default="auto",
        metavar="{auto,helios,spirl,ssp,flat_prior,bc,sac}",
        help="model kind (default auto: read from the zip)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument(
        "--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help="kitchen kwargs, e.g. max_episode_steps:280"
    )
    parser.add_argument("--no-plot", action="store_true", help="do not write the skill-usage pie chart")
    parser.add_argument("--num-threads", type=int, default=1, help="torch CPU threads (default 1; -1 keeps torch's default)")
    return parser


def run(args: argparse.Namespace) -> int:
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.evaluate import check_video_path, evaluate_model, find_gl_backend, print_report, record_video
    from sb3_helios.train import parse_key_values

    if args.num_threads > 0:
        import torch

        torch.set_num_threads(args.num_threads)
    from pathlib import Path

    from sb3_helios.common.validate import check_device, check_env_kwargs, check_output_dir, check_output_file, check_seed
    from sb3_helios.train import check_zip

    env_kwargs = check_env_kwargs(parse_key_values(args.env_kwargs, "--env-kwargs"))
    if args.episodes < 0 or (args.episodes == 0 and args.video is None):
        raise HeliosError(f"--episodes must be >= 1 (or 0 together with --video); got {args.episodes}")
    # The shared validation path, before the model loads: every input and every output place.
    check_seed(args.seed)
    args.device = check_device(args.device)
    if Path(args.model).is_file():
        check_zip(args.model)
    if args.json is not None:
        check_output_file(args.json, "--json")
    elif args.episodes > 0 and not args.no_plot and Path(args.model).is_file():
        check_output_dir(
            Path(args.model).parent, "the model's folder (where the skill-usage chart goes; or pass --json or --no-plot)"
        )
    if args.video is not None:
        check_output_file(args.video, "--video")
    # Check the video writer and find a GL backend before the episodes: no evaluation time is
    # lost when the video cannot be made.
    backend = None
    if args.video is not None:
        check_video_path(args.video)
        print("video: looking for a MuJoCo GL backend (egl, osmesa, ...) in a child process", flush=True)
        backend = find_gl_backend()
    common = dict(seed=args.seed, tasks=args.tasks, deterministic=args.deterministic, algo=args.algo,
                  device=args.device, env_kwargs=env_kwargs)  # fmt: skip
    if args.episodes > 0:
        print(f"evaluating {args.model}: {args.episodes} episode(s) ...", flush=True)
        report = evaluate_model(args.model, episodes=args.episodes, json_path=args.json, plot=not args.no_plot, **common)
        print_report(report)
        if args.json:
            print(f"report: {args.json}")
    if args.video is not None:
        print(f"video: rendering one episode with MUJOCO_GL={backend} (every env step is a frame; minutes on a CPU) ...",
              flush=True)  # fmt: skip
        path = record_video(args.model, args.video, backend=backend, **common)
        print(f"video: {path}")
    return 0
