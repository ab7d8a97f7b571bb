"""Pictures of kitchen episodes on a CPU: frame settings, videos (MP4, else GIF), snapshot strips and skill galleries.

Frames come from Gymnasium's render API (``render_mode="rgb_array"`` and the ``width`` / ``height``
of FrankaKitchen-v1) through the headless GL backend of :mod:`sb3_helios.common.gl`. On Mesa's
llvmpipe the kitchen's four shadow-casting lights cost about four fifths of a frame's time, which
barely depends on the frame size, so :class:`RenderSettings` turns shadows off by default and
uses 4x multisampling (the model's own: 8x): several times faster, the scene otherwise as the env
draws it.

A skill gallery shows what a skill model's DPM components do: one row per component, its mean
latent decoded closed loop for the skill horizon (L env steps) from the env's reset state, the
row labelled with the component's DPM weight (its usage share in the prior).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_helios.common.errors import HeliosError

#: Default square frame size and video frame stride: one 280-step episode (141 frames) in about a
#: minute on 2 busy cores (llvmpipe, shadows off: 2-2.7 frames/s at 320 px; with shadows 0.2-0.5).
DEFAULT_FRAME_SIZE = 320
DEFAULT_FRAME_STRIDE = 2
#: Snapshots in a video's strip (the paper's figure of an episode has a handful).
DEFAULT_STRIP_FRAMES = 8
#: Video containers written through imageio's ffmpeg plugin; GIF needs Pillow only.
FFMPEG_SUFFIXES: tuple[str, ...] = (".mp4", ".mov", ".mkv", ".avi")


@dataclass(frozen=True)
class RenderSettings:
    """How frames are rendered: square size, every how many env steps, shadows, multisampling (what a CPU frame costs)."""

    size: int = DEFAULT_FRAME_SIZE
    stride: int = DEFAULT_FRAME_STRIDE
    shadows: bool = False
    multisample: int = 4

    def __post_init__(self) -> None:
        if not 16 <= int(self.size) <= 4096 or int(self.size) % 2:
            raise HeliosError(
                f"--frame-size must be an even number of pixels from 16 to 4096 (H.264 wants even sizes); got {self.size}"
            )
        if int(self.stride) < 1:
            raise HeliosError(f"--frame-stride must be >= 1; got {self.stride}")

    def env_kwargs(self) -> dict[str, int]:
        """The kitchen's render kwargs (FrankaKitchen-v1 passes ``width`` / ``height`` to its MuJoCo renderer)."""
        return {"width": int(self.size), "height": int(self.size)}


def apply_render_settings(env: Any, settings: RenderSettings) -> None:
    """Set the env's MuJoCo model to ``settings``' quality; call before the first frame (the GL buffers are made then)."""
    model = env.unwrapped.model
    model.vis.quality.offsamples = int(settings.multisample)
    if not settings.shadows:
        model.light_castshadow[:] = False


def frames_per_second(env: Any, stride: int) -> float:
    """Playback rate that shows the episode in real time: the env's control rate over the frame stride."""
    unwrapped = env.unwrapped
    rate = float(unwrapped.metadata.get("render_fps") or 1.0 / float(getattr(unwrapped, "dt", 0.08)))
    return rate / max(int(stride), 1)


@contextmanager
def gl_errors(backend: str | None) -> Iterator[None]:
    """Turn a GL failure (many exception types) into a one-line HeliosError naming the backend."""
    try:
        yield
    except HeliosError:
        raise
    except Exception as exc:
        raise HeliosError(
            f"rendering with MUJOCO_GL={backend or os.environ.get('MUJOCO_GL')} failed ({type(exc).__name__}: {exc}); "
            "try another backend (MUJOCO_GL=egl or osmesa)"
        ) from None


# --------------------------------------------------------------------------- video files
def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 here (imageio-ffmpeg with an ffmpeg executable)."""
    if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
        return False
    import imageio_ffmpeg

    try:
        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except RuntimeError:
        return False


def video_output_path(path: str | os.PathLike) -> Path:
    """The file a ``--video`` path gets: itself, or the same name as .gif where ffmpeg is unavailable."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        return path
    if suffix not in FFMPEG_SUFFIXES:
        raise HeliosError(f"--video {str(path)!r}: use a .mp4 (or .gif) file name")
    return path if ffmpeg_available() else path.with_suffix(".gif")


def strip_output_path(video_path: str | os.PathLike) -> Path:
    """The snapshot strip written beside a video: ``<stem>_strip.png``."""
    video_path = Path(video_path)
    return video_path.with_name(f"{video_path.stem}_strip.png")


def write_video(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float) -> Path:
    """Write ``frames`` as MP4 (imageio-ffmpeg) or GIF (Pillow) by ``path``'s suffix, through a temporary file."""
    path = Path(path)
    if not frames:
        raise HeliosError(f"no frames to write to {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        if path.suffix.lower() == ".gif":
            _write_gif(frames, tmp, fps)
        else:
            import imageio.v2 as imageio

            imageio.mimsave(tmp, list(frames), fps=fps, macro_block_size=1)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _write_gif(frames: Sequence[np.ndarray], path: Path, fps: float) -> None:
    """A looping GIF with Pillow (a dependency of matplotlib, so always there)."""
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    duration = max(int(round(1000.0 / max(fps, 1e-3))), 20)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)


def pick_snapshots(n_frames: int, n: int) -> list[int]:
    """``n`` frame indices spread evenly over ``n_frames``, first and last included."""
    if n_frames <= 0:
        return []
    return sorted({int(round(i)) for i in np.linspace(0, n_frames - 1, max(min(n, n_frames), 1))})


# --------------------------------------------------------------------------- skill gallery
@dataclass
class GalleryRow:
    """One DPM component's row: its index, DPM weight, mean latent, and the frames of its decoded skill."""

    component: int
    weight: float
    z: np.ndarray
    frames: list[np.ndarray] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        """The row's label: component and usage share."""
        return f"component {self.component}\n{100 * self.weight:.1f} % of skills"


def component_latents(skill_model: Any) -> list[GalleryRow]:
    """Each DPM component's mean latent and weight, most used first (a model without a DPM: its N(0, I) mean)."""
    dpm = skill_model.dpm
    if dpm is None:
        return [GalleryRow(0, 1.0, np.zeros(skill_model.latent_dim, dtype=np.float64))]
    weights, means = np.asarray(dpm.weights_, dtype=np.float64), np.asarray(dpm.means_, dtype=np.float64)
    return [GalleryRow(int(k), float(weights[k]), means[k]) for k in np.argsort(-weights, kind="stable")]


def make_skill_env(
    skill_model: Any, settings: RenderSettings, frames: list, steps: list, env_kwargs: dict | None = None,
    env_id: str | None = None,
) -> Any:  # fmt: skip
    """``env_id``'s env (None: the default domain's) rendering -> frame capture every ``settings.stride`` env steps
    -> the skill model's decoder wrapper."""
    from sb3_helios.envs.skill_wrapper import SkillActionWrapper
    from sb3_helios.training.envs import env_domain
    from sb3_helios.training.evaluation import FrameCapture

    domain = env_domain(env_id)
    kwargs = {**domain.env_kwargs(env_kwargs), "max_episode_steps": skill_model.horizon + 1, "disable_env_checker": True}
    env = domain.make_env(render_mode="rgb_array", **{**kwargs, **settings.env_kwargs()})
    apply_render_settings(env, settings)
    return SkillActionWrapper(
        FrameCapture(env, frames, stride=settings.stride, steps=steps), skill_model, return_actions=False
    )


def decode_gallery_rows(
    skill_model: Any,
    settings: RenderSettings,
    seed: int = 0,
    env_kwargs: dict | None = None,
    progress: Callable[[GalleryRow], None] | None = None,
    env_id: str | None = None,
) -> list[GalleryRow]:
    """Decode each component's mean latent closed loop for L env steps from ``reset(seed)``, capturing its frames."""
    from sb3_helios.envs.skill_wrapper import latent_to_action

    rows = component_latents(skill_model)
    frames: list[np.ndarray] = []
    steps: list[int] = []
    env = make_skill_env(skill_model, settings, frames, steps, env_kwargs, env_id)
    try:
        for row in rows:
            frames.clear()
            steps.clear()
            env.reset(seed=int(seed))
            env.step(latent_to_action(row.z, env.latent_bound, env.latent_map))
            row.frames, row.steps = list(frames), list(steps)
            if progress is not None:
                progress(row)
    finally:
        env.close()
    return rows
