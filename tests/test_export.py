"""`helios-sb3 export`: an inference export acts as its zip does (same actions, same report, same video), is small, refuses bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import make_tiny_skill_model

import sb3_helios.evaluate as evaluate_module
from sb3_helios import InferencePolicy, export_policy
from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.export import EXPORT_FORMAT, is_export_file
from sb3_helios.rendering import RenderSettings
from sb3_helios.skills.dpm import DirichletProcessMixture
from sb3_helios.training.zips import method_of_zip

ENV = "FrankaKitchen-v1"
HORIZON = 3
EPISODE = 30
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000"]
NETS = {
    "helios": "policy_kwargs:dict(net_arch=[32, 32])",
    # A non-default activation: the export names it by import path.
    "sac": "policy_kwargs:dict(net_arch=dict(pi=[32, 32], qf=[32, 32]), activation_fn=nn.LeakyReLU)",
    "flat_prior": "policy_kwargs:dict(net_arch=[32, 32])",
}
STEPS = {"helios": 60, "sac": 40, "flat_prior": 40}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def zips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Tiny runs trained a few updates (the actors have left their init): HeliosSAC on a DPM prior, SAC, FlatPriorSAC."""
    from sb3_helios.baselines import FlatActionPrior

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("export_runs")
    # BatchNorm statistics and observation normalisation off their defaults: they must travel too.
    skill_model = make_tiny_skill_model(latent_dim=4, horizon=HORIZON)
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(-1.0, 0.3, (300, 4)), rng.normal(1.0, 0.3, (300, 4))])
    skill_model.dpm = DirichletProcessMixture(random_state=0, min_birth_atoms=50, birth_max_atoms=600).fit(z)
    assert skill_model.n_components == 2
    priors = {"helios": skill_model.save(root / "sm.pt")}
    torch.manual_seed(0)
    priors["flat_prior"] = FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(root / "flat_prior.pt")
    paths = {}
    for algo in ("helios", "sac", "flat_prior"):
        prior = ["--prior", str(priors[algo])] if algo in priors else []
        argv = ["train", "--algo", algo, *prior, "-n", str(STEPS[algo]), "-f", str(root / "logs"), "--seed", "0",
                "--verbose", "0", "--eval-freq", "0", "--env-kwargs", f"max_episode_steps:{EPISODE}",
                "-params", *TINY, NETS[algo]]  # fmt: skip
        assert main(argv) == 0
        paths[algo] = root / "logs" / algo / f"{ENV}_1" / f"{ENV}.zip"
    paths["prior"] = priors["helios"]
    return paths


@pytest.fixture(scope="module")
def exports(zips: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each zip's export, written outside its run folder (what the run said travels in the file)."""
    out = tmp_path_factory.mktemp("exports")
    return {algo: export_policy(zips[algo], out / f"{algo}.pt") for algo in ("helios", "sac", "flat_prior")}


def _observations(model: Any, family: str) -> np.ndarray:
    """Observations of the evaluation env (resets, then random actions), and some off it: (n, 59) float32."""
    env = evaluate_module.make_eval_env(model, family, {"max_episode_steps": EPISODE})
    env.action_space.seed(0)
    obs = []
    for seed in range(3):
        obs.append(env.reset(seed=seed)[0])
        for _ in range(3):
            obs.append(env.step(env.action_space.sample())[0])
    env.close()
    batch = np.asarray(obs, dtype=np.float32)
    noisy = batch + np.random.default_rng(0).normal(0.0, 0.5, batch.shape).astype(np.float32)
    return np.concatenate([batch, noisy])


@pytest.mark.parametrize("algo", ["helios", "sac", "flat_prior"])
def test_export_gives_the_zips_actions(algo: str, zips: dict[str, Path], exports: dict[str, Path]) -> None:
    model, family = evaluate_module.load_for_evaluation(zips[algo])
    policy, export_family = evaluate_module.load_for_evaluation(exports[algo])
    assert isinstance(policy, InferencePolicy) and export_family == family == policy.family
    assert policy.method == method_of_zip(zips[algo]) == algo
    assert policy.num_timesteps == model.num_timesteps > 0 and policy.device == model.device
    assert policy.observation_space == model.observation_space and policy.action_space == model.action_space
    # Every actor tensor is the zip's (and nothing else: no critic).
    ours, theirs = policy.actor.state_dict(), model.policy.actor.state_dict()
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    obs = _observations(model, family)
    for o in obs[::5]:  # one observation at a time, as an episode asks
        assert np.array_equal(policy.predict(o, deterministic=True)[0], model.predict(o, deterministic=True)[0])
    mean = model.predict(obs, deterministic=True)[0]
    assert np.array_equal(policy.predict(obs, deterministic=True)[0], mean)
    for seed in range(3):  # stochastic: the same draws under the same torch seed
        torch.manual_seed(seed)
        sampled = model.predict(obs, deterministic=False)[0]
        torch.manual_seed(seed)
        assert np.array_equal(policy.predict(obs, deterministic=False)[0], sampled)
        assert not np.allclose(sampled, mean)  # the stochastic path ran
    if family == "helios":
        ours, theirs = policy.skill_model.state_dict(), model.skill_model.state_dict()
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
        z = np.random.default_rng(1).normal(0.0, 1.5, (50, 4))
        assert np.array_equal(policy.skill_model.dpm.predict(z), model.skill_model.dpm.predict(z))
        wrapped, zipped = policy.wrap_env(_raw_env()), model.wrap_env(_raw_env())
        assert wrapped.skill_wrapper_config == zipped.skill_wrapper_config and wrapped.horizon == HORIZON
    else:
        assert policy.skill_model is None
        with pytest.raises(HeliosError, match="acts on the raw env"):
            policy.wrap_env(_raw_env())


def _raw_env() -> Any:
    from sb3_helios.envs.kitchen import make_kitchen_env

    return make_kitchen_env(max_episode_steps=EPISODE)


def _leaves(value: Any) -> list[Any]:
    if isinstance(value, dict):
        return [leaf for key, v in value.items() for leaf in [key, *_leaves(v)]]
    if isinstance(value, (list, tuple)):
        return [leaf for v in value for leaf in _leaves(v)]
    return [value]


def test_export_is_plain_small_and_told_by_content(zips: dict[str, Path], exports: dict[str, Path], tmp_path: Path) -> None:
    for algo, path in exports.items():
        payload = torch.load(path, weights_only=True)  # no pickled classes
        assert payload["format"] == EXPORT_FORMAT and payload["method"] == algo
        plain = (type(None), bool, int, float, str, torch.Tensor)
        assert all(type(leaf) in plain for leaf in _leaves(payload)), algo
        assert not any("critic" in key for key in payload["actor"]["state_dict"])
        # The run's env travels in the file: its zip sat in a run folder.
        assert payload["run"]["env"] == ENV and payload["run"]["env_kwargs"]["max_episode_steps"] == EPISODE
        assert path.stat().st_size < zips[algo].stat().st_size / 2, algo
        # Told by content, not by name: renamed to .zip it is still an export; a zip renamed .pt is not.
        disguised = shutil.copy(path, tmp_path / f"{algo}.zip")
        assert is_export_file(disguised) and evaluate_module.is_model_zip(disguised)
        assert not is_export_file(shutil.copy(zips[algo], tmp_path / f"{algo}.pt"))
    assert not is_export_file(zips["prior"]) and not evaluate_module.is_model_zip(zips["prior"])


def test_reference_sized_helios_export_is_a_fraction_of_its_zip(tmp_path: Path) -> None:
    """The shipped kitchen prior and the reference 6 x 256 twin critics (no training): ~10 MB of zip, ~1.4 MB of export."""
    from sb3_helios import HeliosSAC, SkillActionWrapper, SkillModel

    skill_model = SkillModel.load("kitchen-helios")
    env = SkillActionWrapper(_raw_env(), skill_model, return_actions=False)
    model = HeliosSAC("MlpPolicy", env, skill_model=skill_model, buffer_size=10, learning_starts=10, seed=0,
                      policy_kwargs={"net_arch": {"qf": [256] * 6}}, device="cpu")  # fmt: skip
    model.save(tmp_path / "reference.zip")
    path = export_policy(tmp_path / "reference.zip", tmp_path / "reference.pt")
    size, zip_size = path.stat().st_size, (tmp_path / "reference.zip").stat().st_size
    assert size < 3e6 and size < zip_size / 4, (size, zip_size)
    env.close()


@pytest.mark.parametrize("deterministic", [True, False])
def test_evaluate_reports_the_same_on_the_export(
    deterministic: bool, zips: dict[str, Path], exports: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    load = evaluate_module.load_for_evaluation

    def load_then_seed(*args: Any, **kwargs: Any) -> Any:
        # A stochastic evaluation draws from torch's global stream, which loading a zip (SB3 builds and
        # initialises the whole policy) moves more than loading an export: the same seed after either.
        loaded = load(*args, **kwargs)
        torch.manual_seed(0)
        return loaded

    monkeypatch.setattr(evaluate_module, "load_for_evaluation", load_then_seed)
    for algo in ("helios", "sac"):
        reports = []
        for path in (zips[algo], exports[algo]):
            report = evaluate_module.evaluate_model(path, episodes=2, deterministic=deterministic, plot=False).to_dict()
            reports.append({k: v for k, v in report.items() if k != "model"})
        assert reports[0] == reports[1], algo
        # The run's tasks and episode length came with the export (it lies in no run folder).
        assert reports[1]["episode_env_steps"]["mean"] == EPISODE and reports[1]["algo"] == algo
    if deterministic:  # and from the command line, with the skill-usage chart
        out = tmp_path / "export.json"
        assert main(["evaluate", str(exports["helios"]), "--episodes", "2", "--json", str(out)]) == 0
        report = json.loads(out.read_text())
        assert report["n_skills"] == 2 * EPISODE // HORIZON == sum(report["skill_usage"]["counts"])
        assert Path(report["skill_usage"]["pie_chart"]).is_file()


def test_video_and_gallery_of_an_export(
    zips: dict[str, Path], exports: dict[str, Path], tmp_path: Path, gl_backend: str
) -> None:
    settings = RenderSettings(size=32, stride=1)
    for algo in ("helios", "sac"):
        episodes = [evaluate_module.render_episode(p, env_kwargs={"max_episode_steps": 4}, settings=settings)
                    for p in (zips[algo], exports[algo])]  # fmt: skip
        assert episodes[0].result == episodes[1].result and episodes[0].steps == episodes[1].steps
        assert all(np.array_equal(a, b) for a, b in zip(episodes[0].frames, episodes[1].frames))
    video = tmp_path / "export.gif"
    argv = ["evaluate", str(exports["helios"]), "--episodes", "0", "--video", str(video), "--frame-size", "32",
            "--strip-frames", "2", "--env-kwargs", "max_episode_steps:4"]  # fmt: skip
    assert main(argv) == 0 and video.is_file()
    # The gallery reads an export's skill model; a flat export has none.
    gallery = evaluate_module.load_skill_model(exports["helios"])
    assert all(
        torch.equal(a, b)
        for a, b in zip(gallery.state_dict().values(), evaluate_module.load_skill_model(zips["helios"]).state_dict().values())
    )
    with pytest.raises(HeliosError, match="has no skills"):
        evaluate_module.check_skill_zip(exports["sac"])


def test_export_command_prints_the_sizes(zips: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "policy.pt"
    assert main(["export", str(zips["sac"]), "--out", str(out)]) == 0
    from sb3_helios.commands.export import _size

    text = capsys.readouterr().out
    sizes = f"{_size(zips['sac'].stat().st_size)} -> {out}: {_size(out.stat().st_size)}"
    assert sizes in text and "% of the zip" in text and "sac (sac)" in text


def test_bad_input_is_one_line_errors(
    zips: dict[str, Path], exports: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a model\n")
    damaged = tmp_path / "damaged.zip"
    data = bytearray(zips["sac"].read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # a few bytes overwritten: a member fails its CRC
    damaged.write_bytes(bytes(data))
    out = tmp_path / "out" / "policy.pt"
    cases = [
        ([str(tmp_path / "missing.zip"), "--out", str(out)], "does not exist"),
        ([str(text), "--out", str(out)], "is not a Stable-Baselines3 model zip"),
        ([str(zips["prior"]), "--out", str(out)], "is not a Stable-Baselines3 model zip"),  # a torch.save file
        ([str(exports["sac"]), "--out", str(out)], "is already an inference export"),
        ([str(damaged), "--out", str(out)], "is damaged"),
        ([str(zips["sac"]), "--out", str(tmp_path)], "is a directory"),
        ([str(zips["sac"]), "--out", str(text / "policy.pt")], "is a file, not a directory"),
        ([str(zips["sac"]), "--out", "/proc/sb3_helios_export/policy.pt"], "cannot be written"),
        ([str(zips["sac"]), "--out", str(zips["sac"])], "is the model zip itself"),
    ]
    capsys.readouterr()
    for argv, message in cases:
        assert main(["export", *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], (argv, err)
        assert not out.exists() and not out.parent.exists()  # no work was done: not even the folder
    # A damaged or foreign export, and an export used as another kind of model.
    overwritten = tmp_path / "overwritten.pt"
    data = bytearray(exports["helios"].read_bytes())  # (its pickle record comes first: still told an export)
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
    overwritten.write_bytes(bytes(data))
    for argv, message in [
        (["evaluate", str(overwritten)], "is damaged"),
        (["evaluate", str(exports["helios"]), "--algo", "sac"], "is an export of a HeliosSAC"),
        (["evaluate", str(exports["sac"]), "--algo", "helios"], "is an export of a flat SAC"),
    ]:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (argv, err)
    with pytest.raises(HeliosError, match="not an sb3-helios inference export"):
        InferencePolicy.load(zips["prior"])
