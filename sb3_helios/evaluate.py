"""Evaluate a trained Phase II agent on FrankaKitchen-v1: subtasks, success, and which skills it used.

Loads a HeliosSAC zip (skill space; the env is rebuilt with ``model.wrap_env``), a FlatPriorSAC
zip (raw env) or an SB3 SAC zip (flat SAC and BC + fine-tune; raw env) as the method saved in the
zip (``helios_method``; an older zip's guessed from its policy class), runs episodes, and reports the mean / std of the
subtasks completed, the success rate (all tasks of the episode done) and, for skill models with
a DPM, how often the chosen skills fall in each DPM component (``skill_model.dpm.predict(z)``,
z being the skill the decoder ran), saved as a pie chart like the paper's skill-ratio figure.

Pictures (:mod:`sb3_helios.rendering`, headless on a CPU): one episode as a video with a strip of
snapshots (:func:`record_video`), and a skill gallery of a skill model's DPM components
(:func:`record_skill_gallery`).
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.gl import find_gl_backend, use_gl_backend
from sb3_helios.common.io import atomic_write_text
from sb3_helios.export import InferencePolicy, export_family, export_run_args, is_export_file, load_export
from sb3_helios.methods import METHODS, SKILL_LOAD_FAMILY
from sb3_helios.rendering import (
    DEFAULT_STRIP_FRAMES,
    GalleryRow,
    RenderSettings,
    apply_render_settings,
    decode_gallery_rows,
    frames_per_second,
    gl_errors,
    pick_snapshots,
    strip_output_path,
    video_output_path,
    write_video,
)
from sb3_helios.training.envs import default_env_kwargs, env_domain

# The protocol (episodes, seeds, the env) is the training runs' and the benchmark's; its pieces keep
# their names here (`from sb3_helios.evaluate import make_eval_env, run_episode`).
from sb3_helios.training.evaluation import (
    EVAL_SEED,
    EpisodeResult,
    PolicyEvaluation,
    evaluate_episodes,
    make_eval_env,
    run_episode,
)
from sb3_helios.training.evaluation import FrameCapture as FrameCapture
from sb3_helios.training.evaluation import find_skill_wrapper as find_skill_wrapper
from sb3_helios.training.run_folders import read_run_args
from sb3_helios.training.zips import detect_algo_family, load_algorithm, method_of_zip

if TYPE_CHECKING:
    from sb3_helios.skills.skill_model import SkillModel

#: ``--algo`` choices at import (``auto`` reads the zip; the others insist on its kind); methods
#: registered later are accepted too.
EVAL_ALGOS: tuple[str, ...] = ("auto", *METHODS)


@dataclass
class EvaluationReport:
    """What ``helios-sb3 evaluate`` reports (see :meth:`to_dict` for the JSON)."""

    model_path: Path
    algo: str  # the run's --algo when known, else the family: "helios" (any HeliosSAC), "flat_prior" or "sac"
    tasks: list[str]
    seed: int
    deterministic: bool
    episodes: list[EpisodeResult]
    skill_counts: list[int] | None = None  # skills per DPM component (skill models with a DPM)
    n_skills: int = 0  # skills chosen in all episodes (skill models)
    pie_chart: Path | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def evaluation(self) -> PolicyEvaluation:
        """The episodes as the protocol summarises them (the training runs' and the benchmark's numbers)."""
        return PolicyEvaluation(self.deterministic, self.episodes)

    @property
    def subtasks(self) -> np.ndarray:
        """Subtasks completed in each episode (float64)."""
        return self.evaluation.subtasks.astype(np.float64)

    @property
    def success_rate(self) -> float:
        """Fraction of the episodes that completed every task."""
        return self.evaluation.success_rate

    def task_completion_rate(self) -> dict[str, float]:
        """Fraction of the episodes that completed each task."""
        return {t: float(np.mean([t in e.tasks_completed for e in self.episodes])) for t in self.tasks}

    def to_dict(self) -> dict[str, Any]:
        """The JSON report (``--json``)."""
        returns, lengths = self.evaluation.returns, self.evaluation.lengths
        usage = None
        if self.skill_counts is not None:
            total = max(sum(self.skill_counts), 1)
            usage = {
                "n_components": len(self.skill_counts),
                "counts": list(self.skill_counts),
                "fractions": [c / total for c in self.skill_counts],
                "pie_chart": None if self.pie_chart is None else str(self.pie_chart),
            }
        return {
            "model": str(self.model_path),
            "algo": self.algo,
            "tasks": list(self.tasks),
            "n_episodes": len(self.episodes),
            "seed": self.seed,
            "deterministic": self.deterministic,
            "subtasks_completed": {"mean": float(self.subtasks.mean()), "std": float(self.subtasks.std())},
            "success_rate": self.success_rate,
            "return": {"mean": float(returns.mean()), "std": float(returns.std())},
            "episode_env_steps": {"mean": float(lengths.mean()), "std": float(lengths.std())},
            "task_completion_rate": self.task_completion_rate(),
            "n_skills": self.n_skills,
            "skill_usage": usage,
            "episodes": [
                {
                    "return": e.episode_return,
                    "env_steps": e.env_steps,
                    "tasks_completed": e.tasks_completed,
                    "success": e.success,
                }
                for e in self.episodes
            ],
            "notes": list(self.notes),
        }


# --------------------------------------------------------------------------- model + env
def run_args(model_path: Path) -> dict[str, Any]:
    """The ``args.yml`` of the RL Zoo run folder holding ``model_path`` ({} if it is not in one); an export's own record first."""
    saved = export_run_args(model_path) if is_export_file(model_path) else {}
    if saved:
        return saved
    for candidate in sorted(model_path.parent.glob("*/args.yml")):
        try:
            data = read_run_args(candidate)
        except HeliosError:
            continue
        if isinstance(data, dict) and "algo" in data:
            return data
    return {}


def run_env(model_path: str | os.PathLike, env_id: str | None = None, tasks: Sequence[str] | None = None,
            env_kwargs: Mapping[str, Any] | None = None) -> tuple[str, dict[str, Any]]:  # fmt: skip
    """The env a zip is evaluated on: ``env_id`` (default: its run's, else the default domain's) and its kwargs.

    The kwargs are the run's (``args.yml``) updated by ``env_kwargs``, then ``tasks``; without a run
    folder, the domain's defaults (the kitchen's 4 tasks and 280 steps).
    """
    from sb3_helios.domains import default_domain

    saved = run_args(Path(model_path))
    env_id = env_id or saved.get("env") or default_domain().env_id
    base_kwargs = dict(saved.get("env_kwargs") or {}) if saved.get("env", env_id) == env_id else {}
    base_kwargs.update(env_kwargs or {})
    return str(env_id), default_env_kwargs(tasks, base_kwargs, env_id)


def load_for_evaluation(model_path: str | os.PathLike, algo: str = "auto", device: str = "cpu") -> tuple[Any, str]:
    """Load a HeliosSAC, FlatPriorSAC or SAC zip, or an inference export of one (:mod:`sb3_helios.export`); returns (model, family).

    The family is ``'helios'``, ``'flat_prior'`` or ``'sac'``; an export is told by its content and loads as an :class:`InferencePolicy`.
    """
    if algo != "auto" and algo not in METHODS:
        raise HeliosError(f"unknown --algo {algo!r}; choose one of: auto, {', '.join(METHODS)}")
    path = Path(model_path)
    if not path.is_file():
        raise HeliosError(f"model {str(path)!r} does not exist; pass a zip written by `helios-sb3 train`")
    if is_export_file(path):
        return load_export(path, algo, device)
    family = detect_algo_family(path)
    if algo == "auto":
        # The method saved in the zip; an older zip's family name is also a method that loads it.
        algo = method_of_zip(path) or family
    return load_algorithm(algo, path, device=device), family


# --------------------------------------------------------------------------- evaluation
def evaluate_model(
    model_path: str | os.PathLike,
    episodes: int = 10,
    seed: int = EVAL_SEED,
    tasks: Sequence[str] | None = None,
    deterministic: bool = True,
    algo: str = "auto",
    device: str = "cpu",
    env_kwargs: dict[str, Any] | None = None,
    json_path: str | os.PathLike | None = None,
    plot: bool = True,
    env_id: str | None = None,
) -> EvaluationReport:
    """Evaluate ``model_path`` for ``episodes`` episodes (episode i seeded ``seed + i``).

    The default ``seed`` is the protocol's :data:`~sb3_helios.training.evaluation.EVAL_SEED`: the
    episodes of ``train``'s and ``bench``'s evaluations, so a final zip scores what its run's last
    point recorded.

    The env, its tasks and episode length default to those of the training run (its ``args.yml``),
    else to the default domain's (:func:`run_env`). Writes ``json_path`` and, for skill models with a DPM, the pie
    chart ``<json or model stem>_skill_usage.png`` beside the JSON (or the model).
    """
    if episodes < 1:
        raise HeliosError(f"--episodes must be >= 1; got {episodes}")
    model_path = Path(model_path)
    model, family = load_for_evaluation(model_path, algo, device)
    saved = run_args(model_path)
    env_id, kwargs = run_env(model_path, env_id, tasks, env_kwargs)
    eval_tasks = list(env_domain(env_id).task_names(kwargs))
    # The method saved in the zip, else (an older zip) the run's args.yml, else the family.
    saved_method = model.method if isinstance(model, InferencePolicy) else method_of_zip(model_path)
    run_algo = saved_method or (saved.get("algo") if saved.get("algo") in METHODS else family)
    if run_algo not in METHODS or METHODS[run_algo].load_family != family:
        run_algo = family  # a zip moved next to another run's args.yml
    env = make_eval_env(model, family, kwargs, env_id=env_id)
    skills: list[np.ndarray] | None = [] if family == SKILL_LOAD_FAMILY else None
    try:
        result = evaluate_episodes(model, env, episodes, len(eval_tasks), deterministic, seed=seed, skills=skills)
    finally:
        env.close()
    report = EvaluationReport(model_path, str(run_algo), eval_tasks, int(seed), bool(deterministic), result.episodes)
    if skills is not None:
        report.n_skills = len(skills)
        dpm = model.skill_model.dpm
        if dpm is None:
            report.notes.append("the skill model has no DPM (single-Gaussian prior): no skill-usage chart")
        elif skills:
            labels = np.asarray(dpm.predict(np.stack(skills)), dtype=np.int64)
            report.skill_counts = np.bincount(labels, minlength=int(model.skill_model.n_components)).tolist()
            if plot:
                from sb3_helios.plots import plot_skill_usage

                anchor = Path(json_path) if json_path is not None else model_path
                report.pie_chart = plot_skill_usage(
                    report.skill_counts,
                    anchor.with_name(f"{anchor.stem}_skill_usage.png"),
                    title=f"{run_algo}: skills chosen, by DPM component",
                )
    if json_path is not None:
        atomic_write_text(json.dumps(report.to_dict(), indent=2) + "\n", json_path)
    return report


def print_report(report: EvaluationReport) -> None:
    """The report as rich tables on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    data = report.to_dict()
    table = Table(title=f"{report.algo} on {', '.join(report.tasks)}", caption=str(report.model_path))
    table.add_column("metric")
    table.add_column("value", justify="right")
    n_tasks = len(report.tasks)
    sub = data["subtasks_completed"]
    table.add_row("episodes", str(data["n_episodes"]) + (" (deterministic)" if report.deterministic else " (stochastic)"))
    table.add_row(f"subtasks completed (of {n_tasks})", f"{sub['mean']:.2f} ± {sub['std']:.2f}")
    table.add_row("success rate (all tasks)", f"{100 * data['success_rate']:.1f} %")
    table.add_row("return", f"{data['return']['mean']:.2f} ± {data['return']['std']:.2f}")
    table.add_row("episode length (env steps)", f"{data['episode_env_steps']['mean']:.1f}")
    for task, rate in data["task_completion_rate"].items():
        table.add_row(f"  {task}", f"{100 * rate:.0f} %")
    console.print(table)
    if report.skill_counts is not None:
        usage = Table(title=f"skills by DPM component ({report.n_skills} skills)")
        usage.add_column("component", justify="right")
        usage.add_column("skills", justify="right")
        usage.add_column("share", justify="right")
        for k, count in enumerate(report.skill_counts):
            usage.add_row(str(k), str(count), f"{100 * count / max(report.n_skills, 1):.1f} %")
        console.print(usage)
        if report.pie_chart is not None:
            console.print(f"pie chart: {report.pie_chart}")
    for note in report.notes:
        console.print(f"note: {note}")


# --------------------------------------------------------------------------- pictures
@dataclass
class EpisodeVideo:
    """What ``--video`` wrote: the video (MP4, or GIF without ffmpeg), its snapshot strip, the frames' env steps, the wall time."""

    video: Path
    strip: Path | None
    steps: list[int]
    seconds: float


@dataclass
class RenderedEpisode:
    """One rendered episode: its frames, the env step of each, its result, the real-time playback rate, the env's tasks."""

    frames: list[np.ndarray]
    steps: list[int]
    result: EpisodeResult
    fps: float
    tasks: list[str]


def render_episode(
    model_path: str | os.PathLike,
    seed: int = EVAL_SEED,
    tasks: Sequence[str] | None = None,
    deterministic: bool = True,
    algo: str = "auto",
    device: str = "cpu",
    env_kwargs: dict[str, Any] | None = None,
    backend: str | None = None,
    settings: RenderSettings | None = None,
    env_id: str | None = None,
) -> RenderedEpisode:
    """Run one episode of the evaluation protocol's env, rendering a frame every ``settings.stride`` env steps (and the last)."""
    settings = settings or RenderSettings()
    backend = backend or find_gl_backend()
    use_gl_backend(backend)
    model, family = load_for_evaluation(model_path, algo, device)
    env_id, kwargs = run_env(model_path, env_id, tasks, env_kwargs)
    eval_tasks = list(env_domain(env_id).task_names(kwargs))
    kwargs.update(settings.env_kwargs())
    frames: list[np.ndarray] = []
    steps: list[int] = []
    with gl_errors(backend):
        env = make_eval_env(model, family, kwargs, render_mode="rgb_array", frames=frames, frame_stride=settings.stride,
                            frame_steps=steps, env_id=env_id)  # fmt: skip
        try:
            apply_render_settings(env, settings)
            result = run_episode(model, env, seed, deterministic, None)
            fps = frames_per_second(env, settings.stride)
        finally:
            env.close()
    return RenderedEpisode(frames, steps, result, fps, eval_tasks)


def model_name(path: str | os.PathLike) -> str:
    """A model's name for a picture's title: its folder and file (``prior/skill_model.pt``), or a shipped prior's name."""
    path = Path(path)
    return f"{path.parent.name}/{path.name}" if path.parent.name else path.name


def write_snapshot_strip(episode: RenderedEpisode, path: str | os.PathLike, n: int, name: str, seed: int) -> Path:
    """``n`` snapshots of ``episode`` side by side in one PNG, each with its env step, the title saying what got done."""
    from sb3_helios.plots import plot_snapshot_strip

    picks = pick_snapshots(len(episode.frames), n)
    done = episode.result.tasks_completed
    title = (f"{name}: one episode (seed {seed}), {episode.result.env_steps} env steps, "
             f"{len(done)} of {len(episode.tasks)} tasks done" + (f": {', '.join(done)}" if done else ""))  # fmt: skip
    return plot_snapshot_strip([episode.frames[i] for i in picks], [episode.steps[i] for i in picks], path, title)


def record_video(
    model_path: str | os.PathLike,
    video_path: str | os.PathLike,
    seed: int = EVAL_SEED,
    strip_frames: int = DEFAULT_STRIP_FRAMES,
    **episode_kwargs: Any,
) -> EpisodeVideo:
    """Render one episode to a video and a strip of ``strip_frames`` snapshots (``episode_kwargs``: :func:`render_episode`'s).

    The video is ``video_path``, or the same name as .gif where ffmpeg is unavailable; the strip
    is ``<video stem>_strip.png`` beside it (none for ``strip_frames=0``).
    """
    started = time.perf_counter()
    video_path = video_output_path(video_path)
    episode = render_episode(model_path, seed, **episode_kwargs)
    write_video(episode.frames, video_path, episode.fps)
    strip = None
    if strip_frames > 0:
        strip = write_snapshot_strip(episode, strip_output_path(video_path), strip_frames, model_name(model_path), seed)
    return EpisodeVideo(video_path, strip, episode.steps, time.perf_counter() - started)


def is_model_zip(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an SB3 model zip (a torch.save file is a zip too, without SB3's ``data`` record) or an inference export."""
    try:
        with zipfile.ZipFile(path) as archive:
            return "data" in archive.namelist() or is_export_file(path)
    except (OSError, zipfile.BadZipFile, ValueError):
        return False


def check_skill_zip(model_path: str | os.PathLike) -> None:
    """Refuse a zip of a flat method (FlatPriorSAC, SAC) for a gallery, before it loads: it has no skills."""
    family = export_family(model_path) if is_export_file(model_path) else detect_algo_family(Path(model_path))
    if family != SKILL_LOAD_FAMILY:
        raise HeliosError(f"{str(model_path)!r} is a {family} model: it has no skills for a gallery")


def load_skill_model(model_path: str | os.PathLike, algo: str = "auto", device: str = "cpu") -> Any:
    """The skill model of a HeliosSAC zip, or a skill_model.pt (or a shipped prior's name) itself."""
    from sb3_helios.skills.skill_model import SkillModel

    if is_model_zip(model_path):
        check_skill_zip(model_path)
        return load_for_evaluation(model_path, algo, device)[0].skill_model
    return SkillModel.load(model_path, device=device)


def skill_model_env_id(skill_model: SkillModel) -> str | None:
    """The env a skill model's data was recorded in: its ``env_id`` metadata, else the domain of its dataset id(s)."""
    from sb3_helios.domains import dataset_domain

    metadata = skill_model.metadata
    if metadata.get("env_id"):
        return str(metadata["env_id"])
    for dataset_id in metadata.get("datasets") or [metadata.get("dataset_id")]:  # priors from before env_id was recorded
        domain = dataset_domain(str(dataset_id)) if dataset_id else None
        if domain is not None:
            return domain.env_id
    return None


def record_skill_gallery(
    model_path: str | os.PathLike,
    gallery_path: str | os.PathLike,
    seed: int = EVAL_SEED,
    algo: str = "auto",
    device: str = "cpu",
    env_kwargs: dict[str, Any] | None = None,
    backend: str | None = None,
    settings: RenderSettings | None = None,
    env_id: str | None = None,
) -> tuple[Path, list[GalleryRow]]:
    """A skill gallery PNG: one row per DPM component, its mean latent decoded for L env steps from ``reset(seed)``.

    :param env_id: the env it is decoded in; None: the env of the data the skill model was trained on
        (see :func:`skill_model_env_id`), else the default domain's.
    """
    settings = settings or RenderSettings()
    skill_model = load_skill_model(model_path, algo, device)
    env_id = env_id or skill_model_env_id(skill_model)
    backend = backend or find_gl_backend()
    use_gl_backend(backend)
    kwargs = {k: v for k, v in (env_kwargs or {}).items() if k not in ("max_episode_steps", "width", "height")}
    with gl_errors(backend):
        rows = decode_gallery_rows(skill_model, settings, seed, kwargs, env_id=env_id)
    from sb3_helios.plots import plot_skill_gallery

    kind = "each DPM component's mean latent" if skill_model.dpm is not None else "the N(0, I) prior's mean (no DPM)"
    title = (f"{model_name(model_path)}: {kind},\ndecoded closed loop for L = {skill_model.horizon} env steps "
             f"from the reset state (seed {seed})")  # fmt: skip
    path = plot_skill_gallery([r.frames for r in rows], [r.label for r in rows], [r.steps for r in rows], gallery_path, title)
    return path, rows
