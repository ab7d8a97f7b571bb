"""``helios-sb3 evaluate``: subtasks, success rate and DPM skill usage of a trained agent; its pictures (video, snapshots, skill gallery)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sb3_helios.rendering import RenderSettings

#: The protocol's first evaluation seed, :data:`sb3_helios.training.evaluation.EVAL_SEED` (written out to keep
#: this parser light; tests/test_evaluate.py checks that they agree).
EVAL_SEED = 1_000_000
#: sb3_helios.rendering's defaults, written out for the same reason (and checked the same way).
FRAME_SIZE, FRAME_STRIDE, STRIP_FRAMES = 320, 2, 8

#: The help's epilog; :func:`_epilog` fills in the default domain's env id, tasks and episode length.
EPILOG = """\
The kind of model (HeliosSAC in skill space, FlatPriorSAC or SAC on raw actions; a BC +
fine-tune zip is a SAC zip) is read from the zip. Tasks and episode length default to those
of the training run (<run>/<env>/args.yml), else to the default domain's ({default_env}:
{default_tasks}; {default_steps} steps). Episode i is seeded SEED + i.

Pictures render headless on a CPU: without a display, MUJOCO_GL is set to an installed
backend (EGL with Mesa's llvmpipe: apt-get install libegl1 libgl1-mesa-dri; or OSMesa:
libosmesa6). Shadows are off unless --shadows (they cost most of a CPU frame); a 280-step
episode at the default size and stride renders in about a minute. Without ffmpeg
(pip install imageio-ffmpeg, the [video] extra) the video is a GIF.

examples:
  helios-sb3 evaluate logs/helios/FrankaKitchen-v1_1/best_model.zip --episodes 20 --json eval.json
  helios-sb3 evaluate logs/sac/FrankaKitchen-v1_1/FrankaKitchen-v1.zip --stochastic
  helios-sb3 evaluate model.zip --episodes 0 --video rollout.mp4   # + rollout_strip.png
  helios-sb3 evaluate runs/prior/skill_model.pt --gallery skills.png
"""


def _epilog() -> str:
    """:data:`EPILOG` with the default domain's env id, tasks and episode length (from the registry)."""
    from sb3_helios.domains import default_domain

    domain = default_domain()
    return EPILOG.format(
        default_env=domain.env_id,
        default_tasks=", ".join(domain.task_names()),
        default_steps=domain.default_env_kwargs.get("max_episode_steps", "the env's"),
    )


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Kept light: every helios-sb3 call builds this parser; the library loads in run() (the registries import no torch).
    from sb3_helios.domains import default_domain
    from sb3_helios.methods import method_names

    parser = subparsers.add_parser(
        "evaluate",
        help="evaluate a trained agent: subtasks, success rate, skill usage (+ video)",
        description="Run episodes of a HeliosSAC, FlatPriorSAC or SAC zip on its env (--env) and report the subtasks "
        "completed (mean / std), the success rate (all tasks done) and, for skill models, how often each DPM "
        "component was chosen (with a pie chart).",
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "model",
        help="a model zip written by `helios-sb3 train` (<env>.zip, best_model.zip, a checkpoint); "
        "with --gallery also a skill_model.pt or a shipped prior's name",
    )
    parser.add_argument(
        "--episodes", type=int, default=10, help="evaluation episodes (default 10; 0 with --video or --gallery: pictures only)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=EVAL_SEED,
        help=f"seed of the first episode (default {EVAL_SEED:,}: the episodes of train's and bench's evaluations)",
    )
    parser.add_argument(
        "--env", default=None, help=f"environment id (default: the training run's, else {default_domain().env_id})"
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        help="the env's tasks, for an env with a task list like the kitchen's (default: the training run's)",
    )
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--deterministic", dest="deterministic", action="store_true", default=True, help="mean actions (default)"
    )
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", help="sample actions from the policy")
    parser.add_argument(
        "--json", default=None, metavar="OUT.json", help="write the report as JSON (the pie chart goes beside it)"
    )
    parser.add_argument(
        "--video",
        default=None,
        metavar="OUT.mp4",
        help="render one episode to a video (a .gif without ffmpeg) and a strip of snapshots, OUT_strip.png",
    )
    parser.add_argument(
        "--gallery",
        default=None,
        metavar="OUT.png",
        help="a skill gallery: each DPM component's mean skill decoded from the reset state, one row each "
        "(MODEL: a HeliosSAC zip, or a skill_model.pt / shipped prior, which needs no episodes)",
    )
    parser.add_argument(
        "--frame-size", type=int, default=FRAME_SIZE, metavar="PX", help=f"square frame size (default {FRAME_SIZE})"
    )
    parser.add_argument(
        "--frame-stride",
        type=int,
        default=FRAME_STRIDE,
        metavar="N",
        help=f"a frame every N env steps (default {FRAME_STRIDE}; the video plays in real time)",
    )
    parser.add_argument(
        "--strip-frames",
        type=int,
        default=STRIP_FRAMES,
        metavar="N",
        help=f"snapshots in the video's strip (default {STRIP_FRAMES}; 0: none)",
    )
    parser.add_argument("--shadows", action="store_true", help="render the env's shadows (several times slower on a CPU)")
    parser.add_argument(
        "--algo",
        default="auto",
        metavar="{" + ",".join(("auto", *method_names())) + "}",
        help="model kind (default auto: read from the zip)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=None,
        metavar="KEY:VALUE",
        help="env kwargs, e.g. max_episode_steps:280 (default: the training run's)",
    )
    parser.add_argument("--no-plot", action="store_true", help="do not write the skill-usage pie chart")
    parser.add_argument("--num-threads", type=int, default=1, help="torch CPU threads (default 1; -1 keeps torch's default)")
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sb3_helios.common.errors import HeliosError
    from sb3_helios.common.validate import (
        check_device,
        check_env_kwargs,
        check_num_threads,
        check_output_dir,
        check_output_file,
        check_seed,
    )
    from sb3_helios.evaluate import evaluate_model, find_gl_backend, is_model_zip, print_report
    from sb3_helios.export import is_export_file
    from sb3_helios.training.hyperparams import parse_key_values
    from sb3_helios.training.zips import check_zip

    if check_num_threads(args.num_threads) > 0:
        import torch

        torch.set_num_threads(args.num_threads)
    from sb3_helios.evaluate import run_env

    env_id, _ = run_env(args.model, args.env) if Path(args.model).is_file() else (args.env, None)
    env_kwargs = check_env_kwargs(parse_key_values(args.env_kwargs, "--env-kwargs"), env_id=env_id)
    # A skill model (skill_model.pt, a shipped prior's name) makes a gallery only: no episodes, no video.
    skills_only = args.gallery is not None and not is_model_zip(args.model)
    episodes = 0 if skills_only else args.episodes
    if episodes < 0 or (episodes == 0 and args.video is None and args.gallery is None):
        raise HeliosError(f"--episodes must be >= 1 (or 0 together with --video or --gallery); got {args.episodes}")
    # The shared validation path, before the model loads: every input and every output place.
    check_seed(args.seed)
    args.device = check_device(args.device)
    if Path(args.model).is_file() and not skills_only:
        if not is_export_file(args.model):  # an inference export is checked as it loads
            check_zip(args.model)
        _check_env_fit(args.model, env_id, args.tasks, env_kwargs)
    if args.json is not None:
        check_output_file(args.json, "--json")
    elif episodes > 0 and not args.no_plot and Path(args.model).is_file():
        check_output_dir(
            Path(args.model).parent, "the model's folder (where the skill-usage chart goes; or pass --json or --no-plot)"
        )
    settings = _check_pictures(args, skills_only)
    # Check the video writer and find a GL backend before the episodes: no evaluation time is
    # lost when the pictures cannot be made.
    backend = None
    if args.video is not None or args.gallery is not None:
        print("pictures: looking for a MuJoCo GL backend (egl, osmesa) in a child process", flush=True)
        backend = find_gl_backend()
    common = dict(seed=args.seed, tasks=args.tasks, deterministic=args.deterministic, algo=args.algo,
                  device=args.device, env_kwargs=env_kwargs, env_id=env_id)  # fmt: skip
    if episodes > 0:
        print(f"evaluating {args.model}: {episodes} episode(s) ...", flush=True)
        report = evaluate_model(args.model, episodes=episodes, json_path=args.json, plot=not args.no_plot, **common)
        print_report(report)
        if args.json:
            print(f"report: {args.json}")
    if args.video is not None:
        _video(args, backend, settings, common)
    if args.gallery is not None:
        _gallery(args, backend, settings, env_kwargs)
    return 0


def _check_pictures(args: argparse.Namespace, skills_only: bool) -> RenderSettings:
    """The picture flags and places, checked before any work: the render settings, the output files, a skill model's file."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.common.validate import check_output_file
    from sb3_helios.evaluate import check_skill_zip, load_skill_model
    from sb3_helios.rendering import RenderSettings, video_output_path

    if skills_only and args.video is not None:
        raise HeliosError("--video needs a model zip; a skill model makes a --gallery only")
    settings = RenderSettings(size=args.frame_size, stride=args.frame_stride, shadows=args.shadows)
    if args.strip_frames < 0:
        raise HeliosError(f"--strip-frames must be >= 0; got {args.strip_frames}")
    if args.video is not None:
        check_output_file(video_output_path(args.video), "--video")
    if args.gallery is not None:
        check_output_file(args.gallery, "--gallery")
    if skills_only:
        load_skill_model(args.model, device=args.device)  # a missing or damaged skill model: refused before rendering
    elif args.gallery is not None and Path(args.model).is_file():
        check_skill_zip(args.model)
    return settings


def _video(args: argparse.Namespace, backend: str, settings: RenderSettings, common: dict) -> None:
    """Render the episode's video and snapshot strip, saying where they went and how long it took."""
    from sb3_helios.evaluate import record_video
    from sb3_helios.rendering import video_output_path

    path = video_output_path(args.video)
    if path != Path(args.video):
        print(f"video: ffmpeg is unavailable (pip install imageio-ffmpeg): writing {path} instead", flush=True)
    print(f"video: rendering one episode with MUJOCO_GL={backend}, {args.frame_size} px, a frame every "
          f"{args.frame_stride} env step(s) ...", flush=True)  # fmt: skip
    video = record_video(args.model, path, backend=backend, settings=settings, strip_frames=args.strip_frames, **common)
    print(f"video: {video.video} ({len(video.steps)} frames, {video.seconds:.0f} s)")
    if video.strip is not None:
        print(f"snapshots: {video.strip}")


def _gallery(args: argparse.Namespace, backend: str, settings: RenderSettings, env_kwargs: dict) -> None:
    """Render the skill gallery, saying where it went."""
    from sb3_helios.evaluate import is_model_zip, record_skill_gallery, run_env

    print(f"gallery: decoding each DPM component's mean skill with MUJOCO_GL={backend} ...", flush=True)
    env_id = args.env or (run_env(args.model)[0] if is_model_zip(args.model) else None)  # a prior: its data's domain
    path, rows = record_skill_gallery(args.model, args.gallery, seed=args.seed, algo=args.algo, device=args.device,
                                      env_kwargs=env_kwargs, backend=backend, settings=settings, env_id=env_id)  # fmt: skip
    print(f"gallery: {path} ({len(rows)} row(s), one per component)")


def _check_env_fit(model: str, env_id: str, tasks: list[str] | None, env_kwargs: dict[str, object]) -> None:
    """Refuse a zip of another env (an SB3 zip trained on Pendulum, say) before it loads: no traceback from its first step."""
    from sb3_helios.evaluate import run_env
    from sb3_helios.export import check_export_spaces, is_export_file
    from sb3_helios.training.envs import env_dims
    from sb3_helios.training.zips import check_zip_spaces

    env_id, kwargs = run_env(model, env_id, tasks, env_kwargs)
    obs_dim, action_dim = env_dims(kwargs, env_id)
    check = check_export_spaces if is_export_file(model) else check_zip_spaces
    check(model, (obs_dim,), (action_dim,), env_id)
