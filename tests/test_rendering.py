"""Headless rendering: the GL backend chosen without a display, kitchen frames, video files, strips and galleries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sb3_helios.common.gl as gl
import sb3_helios.rendering as rendering
from sb3_helios.common.errors import HeliosError
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.plots import plot_skill_gallery, plot_snapshot_strip
from sb3_helios.rendering import RenderSettings, apply_render_settings, pick_snapshots, video_output_path, write_video

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def fake_frames(n: int, size: int = 32) -> list[np.ndarray]:
    """``n`` distinct RGB frames: a bright square moving across a gradient."""
    base = np.linspace(0, 200, size * size * 3).reshape(size, size, 3).astype(np.uint8)
    frames = []
    for i in range(n):
        frame = base.copy()
        frame[4:12, i % (size - 8) : i % (size - 8) + 8] = 255
        frames.append(frame)
    return frames


# --------------------------------------------------------------------------- the backend
def test_a_users_choice_and_a_display_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gl.sys, "platform", "linux")
    monkeypatch.setattr(gl, "gl_library_installed", lambda backend: True)
    for environ in ({"MUJOCO_GL": "glfw"}, {"DISPLAY": ":0"}, {"WAYLAND_DISPLAY": "wayland-0"}):
        before = dict(environ)
        assert gl.select_gl_backend(environ) is None and environ == before


def test_the_first_installed_backend_is_selected(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gl.sys, "platform", "linux")
    monkeypatch.setattr(gl, "gl_library_installed", lambda backend: backend == "osmesa")
    environ: dict[str, str] = {}
    assert gl.select_gl_backend(environ) == "osmesa"
    assert environ == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    monkeypatch.setattr(gl, "gl_library_installed", lambda backend: True)
    environ = {"PYOPENGL_PLATFORM": "osmesa"}  # a user's PyOpenGL platform decides (the two must agree)
    assert gl.select_gl_backend(environ) == "osmesa" and environ == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    environ = {"PYOPENGL_PLATFORM": "glx"}
    assert gl.select_gl_backend(environ) is None and environ == {"PYOPENGL_PLATFORM": "glx"}
    environ = {}
    assert gl.select_gl_backend(environ) == "egl"  # EGL first
    monkeypatch.setattr(gl, "gl_library_installed", lambda backend: False)
    environ = {}
    assert gl.select_gl_backend(environ) is None and environ == {}


def test_no_working_backend_is_one_line_naming_the_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gl, "probe_gl_backend", lambda backend, timeout_s=60.0: False)
    monkeypatch.setattr(gl, "_RENDERED", set())
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(HeliosError) as info:
        gl.find_gl_backend()
    message = str(info.value)
    assert "\n" not in message and "apt-get install libegl1 libgl1-mesa-dri" in message and "libosmesa6" in message
    monkeypatch.setattr(gl, "AUTO_SELECTED", None)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # a user's choice is the only one tried, and its package named
    with pytest.raises(HeliosError, match=r"tried MUJOCO_GL=osmesa\).*apt-get install libosmesa6") as info:
        gl.find_gl_backend()
    assert "libegl1" not in str(info.value)


# --------------------------------------------------------------------------- frames
def test_kitchen_frames_render_headless(gl_backend: str) -> None:
    env = make_kitchen_env(render_mode="rgb_array", max_episode_steps=10, width=64, height=48, disable_env_checker=True)
    apply_render_settings(env, RenderSettings(size=64))
    try:
        env.reset(seed=0)
        frames = [env.render()]
        for _ in range(2):
            env.step(np.full(9, 0.8, dtype=np.float32))
            frames.append(env.render())
    finally:
        env.close()
    for frame in frames:
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8  # height x width, as asked
        assert frame.std() > 10 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 50  # a scene, not one colour
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved


def test_a_pointmaze_priors_gallery_is_decoded_in_the_maze(tmp_path: Path, gl_backend: str) -> None:
    """A prior's gallery runs in the domain of the data it was trained on (its recorded dataset id), not the kitchen."""
    from conftest import make_tiny_skill_model

    from sb3_helios.evaluate import record_skill_gallery

    skills = make_tiny_skill_model(obs_dim=4, action_dim=2, latent_dim=3, horizon=3)
    skills.metadata["dataset_id"] = "helios/pointmaze-large-v0"
    skills.save(tmp_path / "skill_model.pt")
    path, rows = record_skill_gallery(
        tmp_path / "skill_model.pt", tmp_path / "g.png", settings=RenderSettings(size=32, stride=1)
    )
    assert path.read_bytes()[:8] == PNG_MAGIC and len(rows) == 1
    assert rows[0].steps == [0, 1, 2, 3] and rows[0].frames[0].shape == (32, 32, 3)
    assert not np.array_equal(rows[0].frames[0], rows[0].frames[-1])  # the ball moved


def test_shadows_are_off_by_default_and_can_be_kept(gl_backend: str) -> None:
    for settings, cast in ((RenderSettings(size=32), False), (RenderSettings(size=32, shadows=True), True)):
        env = make_kitchen_env(render_mode="rgb_array", width=32, height=32, disable_env_checker=True)
        apply_render_settings(env, settings)
        model = env.unwrapped.model
        assert bool(model.light_castshadow.any()) is cast and model.vis.quality.offsamples == 4
        env.close()


def test_render_settings_refuse_bad_values() -> None:
    with pytest.raises(HeliosError, match="--frame-size must be an even number"):
        RenderSettings(size=33)
    with pytest.raises(HeliosError, match="--frame-stride must be >= 1"):
        RenderSettings(stride=0)
    assert RenderSettings().env_kwargs() == {"width": rendering.DEFAULT_FRAME_SIZE, "height": rendering.DEFAULT_FRAME_SIZE}


# --------------------------------------------------------------------------- files
def test_videos_are_mp4_or_gif_without_ffmpeg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import imageio.v2 as imageio

    frames = fake_frames(5)
    gif = write_video(frames, tmp_path / "v.gif", fps=6.0)
    assert len(imageio.mimread(gif)) == 5 and not list(tmp_path.glob(".*"))
    if rendering.ffmpeg_available():
        mp4 = write_video(frames, video_output_path(tmp_path / "v.mp4"), fps=6.0)
        assert mp4.suffix == ".mp4" and imageio.get_reader(mp4).count_frames() == 5
    monkeypatch.setattr(rendering, "ffmpeg_available", lambda: False)
    assert video_output_path(tmp_path / "v.mp4") == tmp_path / "v.gif"
    with pytest.raises(HeliosError, match="use a .mp4"):
        video_output_path(tmp_path / "v.webm")


def test_snapshots_spread_over_the_episode() -> None:
    assert pick_snapshots(141, 8) == [0, 20, 40, 60, 80, 100, 120, 140]
    assert pick_snapshots(3, 8) == [0, 1, 2] and pick_snapshots(0, 8) == [] and pick_snapshots(5, 1) == [0]


def test_strip_and_gallery_pngs(tmp_path: Path) -> None:
    from PIL import Image

    strip = plot_snapshot_strip(fake_frames(4), [0, 2, 4, 5], tmp_path / "strip.png", title="an episode")
    assert strip.read_bytes()[:8] == PNG_MAGIC
    width, height = Image.open(strip).size
    assert width >= 4 * 32 and width > 2 * height  # frames side by side
    gallery = plot_skill_gallery(
        [fake_frames(3), fake_frames(3)], ["component 1\n70.0 %", "component 0\n30.0 %"], [[0, 1, 2]] * 2, tmp_path / "g.png"
    )
    assert gallery.read_bytes()[:8] == PNG_MAGIC and not list(tmp_path.glob(".*"))
