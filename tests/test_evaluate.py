"""`helios-sb3 evaluate`: reports, skill usage by DPM component, model detection, video, snapshots, gallery, bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import sb3_helios.envs.kitchen as kitchen_module
import sb3_helios.evaluate as evaluate_module
import sb3_helios.training.evaluation as evaluation_module
from sb3_helios.cli import main
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.evaluate import evaluate_model
from sb3_helios.plots import plot_skill_usage
from sb3_helios.rendering import RenderSettings
from sb3_helios.skills.dpm import DirichletProcessMixture
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

ENV = "FrankaKitchen-v1"
HORIZON = 3
EPISODE = 30
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A HeliosSAC run whose prior has a 2-component DPM, and a flat SAC run (a few seconds each)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    config = SkillNetConfig(hidden_size=16, latent_dim=4, horizon=HORIZON, decoder_layers=1, prior_layers=1)
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(-1.0, 0.3, (300, 4)), rng.normal(1.0, 0.3, (300, 4))])
    dpm = DirichletProcessMixture(random_state=0, min_birth_atoms=50, birth_max_atoms=600).fit(z)
    assert dpm.n_components_ == 2
    prior = root / "sm.pt"
    SkillModel(59, 9, config, dpm=dpm).save(prior)
    common = ["-f", str(root / "logs"), "--seed", "0", "--verbose", "0", "--eval-freq", "0",
              "--env-kwargs", f"max_episode_steps:{EPISODE}", "-params", *TINY]  # fmt: skip
    assert main(["train", "--algo", "helios", "--prior", str(prior), "-n", "60", *common]) == 0
    assert main(["train", "--algo", "sac", "-n", "40", *common]) == 0
    return {
        "prior": prior,
        "helios": root / "logs" / "helios" / f"{ENV}_1" / f"{ENV}.zip",
        "sac": root / "logs" / "sac" / f"{ENV}_1" / f"{ENV}.zip",
    }


@pytest.fixture(scope="module")
def flat_runs(tmp_path_factory: pytest.TempPathFactory, kitchen_dataset) -> dict[str, Path]:
    """Short runs of the two flat baselines: FlatPriorSAC (tiny action prior) and BC + SAC."""
    from sb3_helios.baselines import FlatActionPrior

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("flat_runs")
    torch.manual_seed(0)
    prior = FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(root / "flat_prior.pt")
    common = ["-n", "30", "-f", str(root / "logs"), "--seed", "0", "--verbose", "0", "--eval-freq", "0",
              "--env-kwargs", f"max_episode_steps:{EPISODE}"]  # fmt: skip
    assert main(["train", "--algo", "flat_prior", "--prior", str(prior), *common, "-params", *TINY]) == 0
    assert (
        main(["train", "--algo", "bc", "--dataset", str(kitchen_dataset.path), *common, "-params", *TINY, "bc_epochs:1"]) == 0
    )
    return {algo: root / "logs" / algo / f"{ENV}_1" / f"{ENV}.zip" for algo in ("flat_prior", "bc")}


def test_flat_baselines_evaluate_on_the_raw_env(
    flat_runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_helios.baselines import FlatPriorSAC

    for algo, path in flat_runs.items():
        out = tmp_path / f"{algo}.json"
        assert main(["evaluate", str(path), "--episodes", "1", "--stochastic", "--json", str(out)]) == 0
        report = json.loads(out.read_text())
        # The run's method is reported; one 9-D action per env step, no skills, no DPM chart.
        assert report["algo"] == algo and report["n_skills"] == 0 and report["skill_usage"] is None
        assert report["episode_env_steps"]["mean"] == EPISODE
    model, family = evaluate_module.load_for_evaluation(flat_runs["flat_prior"])
    assert family == "flat_prior" and isinstance(model, FlatPriorSAC)
    env = evaluate_module.make_eval_env(model, family, {"tasks": ["microwave"], "max_episode_steps": EPISODE})
    assert env.action_space.shape == (9,) and not hasattr(env, "skill_model")  # the raw kitchen env
    env.close()
    # A BC zip is an SB3 SAC zip: it evaluates as flat SAC too; a flat-prior zip is neither SAC nor HeliosSAC.
    assert evaluate_module.load_for_evaluation(flat_runs["bc"], algo="sac")[1] == "sac"
    capsys.readouterr()
    for argv, message in [
        (["evaluate", str(flat_runs["flat_prior"]), "--algo", "helios"], "is a FlatPriorSAC"),
        (["evaluate", str(flat_runs["flat_prior"]), "--algo", "sac"], "use --algo flat_prior"),
        (["evaluate", str(flat_runs["bc"]), "--algo", "flat_prior"], "is a flat SAC model"),
    ]:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (argv, err)


def test_helios_report_json_and_skill_usage(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(runs["helios"]), "--episodes", "2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["algo"] == "helios" and report["n_episodes"] == 2 and report["deterministic"] is True
    # The default episodes are the protocol's, those of train's and bench's evaluations.
    assert report["seed"] == evaluation_module.EVAL_SEED
    # Tasks and episode length come from the run's args.yml.
    assert report["tasks"] == ["microwave", "kettle", "bottom burner", "light switch"]
    assert report["episode_env_steps"]["mean"] == EPISODE
    assert set(report["task_completion_rate"]) == set(report["tasks"])
    assert 0.0 <= report["subtasks_completed"]["mean"] <= 4 and 0.0 <= report["success_rate"] <= 1
    # One skill per L env steps; every skill is assigned to one of the 2 DPM components.
    usage = report["skill_usage"]
    assert report["n_skills"] == 2 * EPISODE // HORIZON == sum(usage["counts"])
    assert usage["n_components"] == 2 and abs(sum(usage["fractions"]) - 1) < 1e-9
    chart = tmp_path / "eval_skill_usage.png"
    assert usage["pie_chart"] == str(chart) and chart.read_bytes()[:8] == PNG_MAGIC


def test_skill_usage_counts_are_the_dpm_labels_of_the_decoded_skills(runs: dict[str, Path]) -> None:
    report = evaluate_model(runs["helios"], episodes=1, seed=3, plot=False)
    model, family = evaluate_module.load_for_evaluation(runs["helios"])
    env = evaluate_module.make_eval_env(model, family, {"tasks": report.tasks, "max_episode_steps": EPISODE})
    skills: list[np.ndarray] = []
    evaluate_module.run_episode(model, env, 3, True, skills)
    # The skills are what the decoder ran: z = atanh(a / b) of the box actions, not the actions.
    wrapper = evaluate_module.find_skill_wrapper(env)
    assert wrapper.latent_map == "atanh"
    labels = model.skill_model.dpm.predict(np.stack(skills))
    assert report.skill_counts == np.bincount(labels, minlength=2).tolist()
    # Deterministic evaluation is reproducible.
    assert evaluate_model(runs["helios"], episodes=1, seed=3, plot=False).to_dict() == report.to_dict()


def test_flat_sac_is_detected_and_tasks_can_change(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "sac.json"
    tasks = ["slide cabinet", "hinge cabinet", "top burner"]
    assert main(["evaluate", str(runs["sac"]), "--episodes", "1", "--tasks", *tasks, "--stochastic", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["algo"] == "sac" and report["skill_usage"] is None and report["n_skills"] == 0
    assert report["tasks"] == tasks and report["deterministic"] is False
    assert not list(tmp_path.glob("*.png"))


class OpenMicrowave(gym.Wrapper):
    """Hold the microwave door at its goal angle, so the microwave task completes on the next step."""

    def step(self, action: Any) -> Any:
        robot = self.env.unwrapped.robot_env
        robot.data.qpos[robot.model.jnt_qposadr[robot.model.joint("microwave").id]] = -0.75
        mujoco.mj_forward(robot.model, robot.data)
        return self.env.step(action)


def test_completed_tasks_are_counted_in_reports_and_training_evals(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def kitchen(**kwargs: Any) -> gym.Env:
        return OpenMicrowave(make_kitchen_env(**kwargs))

    # The kitchen domain's factory makes the env of `evaluate`, `train` and `bench` (one protocol,
    # sb3_helios.training.evaluation) and the training env: replaced in its one place.
    monkeypatch.setattr(kitchen_module, "make_kitchen_env", kitchen)
    report = evaluate_model(runs["helios"], episodes=2, tasks=["microwave", "kettle"], plot=False)
    assert [e.tasks_completed for e in report.episodes] == [["microwave"], ["microwave"]]
    assert report.success_rate == 0.0 and report.subtasks.mean() == 1.0
    report = evaluate_model(runs["sac"], episodes=1, tasks=["microwave"], plot=False)
    assert report.success_rate == 1.0 and report.episodes[0].env_steps == 1  # terminates when all are done

    # The same accounting in training: monitor CSV (the training env) and evaluations.npz (the protocol's env).
    logs = tmp_path / "logs"
    argv = ["train", "--algo", "sac", "-n", "20", "-f", str(logs), "--seed", "0", "--verbose", "0", "--tasks", "microwave",
            "kettle", "--eval-freq", "10", "--eval-episodes", "2", "--env-kwargs", "max_episode_steps:5", "-params", *TINY]  # fmt: skip
    assert main(argv) == 0
    run = logs / "sac" / f"{ENV}_1"
    with np.load(run / "evaluations.npz") as evals:
        assert (evals["subtasks"] == 1).all() and not evals["successes"].any()
    rows = (run / "0.monitor.csv").read_text().splitlines()[2:]
    assert rows and all(row.split(",")[-1] == "1" for row in rows)


def test_bad_models_are_one_line_errors(runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = [
        (["evaluate", str(runs["prior"])], "not a Stable-Baselines3 model zip"),
        (["evaluate", str(tmp_path / "missing.zip")], "does not exist"),
        (["evaluate", str(runs["sac"]), "--algo", "helios"], "is a flat SAC model"),
        (["evaluate", str(runs["helios"]), "--algo", "sac"], "is a HeliosSAC"),
        (["evaluate", str(runs["helios"]), "--algo", "ppo"], "unknown --algo"),
        (["evaluate", str(runs["helios"]), "--episodes", "0"], "--episodes must be >= 1"),
        (["evaluate", str(runs["helios"]), "--video", str(tmp_path / "v.webm")], "use a .mp4"),
        (["evaluate", str(runs["helios"]), "--video", str(tmp_path / "v.mp4"), "--frame-size", "33"], "--frame-size must be"),
        (
            ["evaluate", str(runs["helios"]), "--gallery", str(tmp_path / "g.png"), "--frame-stride", "0"],
            "--frame-stride must be",
        ),
        (
            ["evaluate", str(runs["prior"]), "--gallery", str(tmp_path / "g.png"), "--video", str(tmp_path / "v.mp4")],
            "--video needs a model zip",
        ),
        (["evaluate", str(runs["sac"]), "--episodes", "0", "--gallery", str(tmp_path / "g.png")], "has no skills"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], (argv, err)


def test_video_without_a_gl_backend_says_how_to_get_one(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    assert main(["evaluate", str(runs["sac"]), "--episodes", "0", "--video", str(tmp_path / "v.gif")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no GL backend") and "MUJOCO_GL=egl" in err and "Traceback" not in err
    assert not (tmp_path / "v.gif").exists()


def test_video_and_snapshot_strip(runs: dict[str, Path], tmp_path: Path, gl_backend: str) -> None:
    import imageio.v2 as imageio
    from PIL import Image

    from sb3_helios.rendering import ffmpeg_available

    tiny = ["--frame-size", "48", "--frame-stride", "2", "--strip-frames", "3", "--env-kwargs", "max_episode_steps:5"]
    video = tmp_path / "rollout.mp4"
    assert main(["evaluate", str(runs["helios"]), "--episodes", "0", "--video", str(video), *tiny]) == 0
    if not ffmpeg_available():
        video = video.with_suffix(".gif")
    # The reset frame, every 2nd env step and the last (inside the skill wrapper: env steps, not skills).
    frames = [np.asarray(f) for f in imageio.get_reader(video)]
    assert len(frames) == len([0, 2, 4, 5]) and frames[0].shape == (48, 48, 3) and frames[0].std() > 10
    strip = video.with_name("rollout_strip.png")
    assert strip.read_bytes()[:8] == PNG_MAGIC
    width, height = Image.open(strip).size
    assert width > 1.5 * height  # 3 snapshots side by side
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def test_video_is_a_gif_without_ffmpeg(
    runs: dict[str, Path], tmp_path: Path, gl_backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    import imageio.v2 as imageio

    import sb3_helios.rendering as rendering

    monkeypatch.setattr(rendering, "ffmpeg_available", lambda: False)
    video = evaluate_module.record_video(
        runs["sac"], tmp_path / "rollout.mp4", env_kwargs={"max_episode_steps": 3},
        settings=RenderSettings(size=32, stride=1), strip_frames=2,
    )  # fmt: skip
    assert video.video == tmp_path / "rollout.gif" and video.strip == tmp_path / "rollout_strip.png"
    assert video.steps == [0, 1, 2, 3] and len(imageio.mimread(video.video)) == 4
    assert not (tmp_path / "rollout.mp4").exists()


def test_skill_gallery_has_a_row_per_dpm_component(runs: dict[str, Path], tmp_path: Path, gl_backend: str) -> None:
    from sb3_helios.skills.skill_model import SkillModel

    # From the skill model itself (no episodes are run), and from a HeliosSAC zip's skill model.
    out = tmp_path / "gallery.png"
    assert main(["evaluate", str(runs["prior"]), "--gallery", str(out), "--frame-size", "32"]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    settings = RenderSettings(size=32, stride=1)
    path, rows = evaluate_module.record_skill_gallery(runs["helios"], tmp_path / "zip_gallery.png", settings=settings)
    assert path.read_bytes()[:8] == PNG_MAGIC
    dpm = SkillModel.load(runs["prior"]).dpm
    # One row per component, most used first, each its mean latent decoded for L env steps from the reset state.
    assert [r.component for r in rows] == np.argsort(-dpm.weights_).tolist()
    assert [r.weight for r in rows] == pytest.approx(sorted(dpm.weights_, reverse=True))
    for row in rows:
        assert np.allclose(row.z, dpm.means_[row.component]) and f"{100 * row.weight:.1f} %" in row.label
        assert row.steps == list(range(HORIZON + 1)) and row.frames[0].shape == (32, 32, 3)
    assert not np.array_equal(rows[0].frames[-1], rows[1].frames[-1])  # two skills, two endings
    # A model without a DPM: one row, the N(0, I) prior's mean.
    plain = SkillModel(59, 9, SkillModel.load(runs["prior"]).net_config)
    plain_rows = evaluate_module.decode_gallery_rows(plain, settings)
    assert len(plain_rows) == 1 and not plain_rows[0].z.any() and len(plain_rows[0].frames) == HORIZON + 1


def test_skill_usage_pie_chart(tmp_path: Path) -> None:
    path = plot_skill_usage([5, 0, 3], tmp_path / "usage.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert not list(tmp_path.glob(".*"))  # written atomically, no temp file left


def test_evaluate_defaults_to_the_protocols_episodes() -> None:
    """The CLI's light parser writes the protocol's first seed out: it must stay the library's."""
    import inspect

    from sb3_helios.commands import evaluate as evaluate_command

    assert evaluate_command.EVAL_SEED == evaluation_module.EVAL_SEED
    from sb3_helios import rendering

    frame_defaults = (rendering.DEFAULT_FRAME_SIZE, rendering.DEFAULT_FRAME_STRIDE, rendering.DEFAULT_STRIP_FRAMES)
    assert (evaluate_command.FRAME_SIZE, evaluate_command.FRAME_STRIDE, evaluate_command.STRIP_FRAMES) == frame_defaults
    assert inspect.signature(evaluate_model).parameters["seed"].default == evaluation_module.EVAL_SEED
