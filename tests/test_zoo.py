"""The rl_zoo3 plugin on the real skill-level kitchen: ``train``, ``enjoy`` and a 2-trial ``-optimize`` on SQLite."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

import sb3_helios.zoo as zoo  # noqa: E402 - after the skips: it registers into rl_zoo3

ENV = zoo.SKILL_ENV_ID
HORIZON = 3
ROOT = Path(__file__).resolve().parents[1]
#: A tiny config of the packaged one's keys: 30 skills.
TINY = {"n_timesteps": 30, "policy": "MlpPolicy", "learning_starts": 6, "batch_size": 4, "buffer_size": 200,
        "gamma": 0.99, "target_divergence": 5.0, "n_kl_samples": 2, "regularization": "prior",
        "policy_kwargs": "dict(net_arch=dict(qf=[16, 16]))"}  # fmt: skip


@pytest.fixture(scope="module")
def prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("zoo_prior") / "skill_model.pt"
    torch.manual_seed(0)
    SkillModel(59, 9, SkillNetConfig(hidden_size=16, latent_dim=4, horizon=HORIZON, decoder_layers=1, prior_layers=1)).save(
        path
    )
    return path


def zoo_cli(args: list[str], prior: Path, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m sb3_helios.zoo ARGS`` in a child process with the prior in ``HELIOS_PRIOR``."""
    env = dict(os.environ, HELIOS_PRIOR=str(prior), OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "sb3_helios.zoo", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_registration_and_packaged_configs(prior: Path) -> None:
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_helios.helios_sac import HeliosSAC
    from sb3_helios.train import valid_hyperparam_keys

    assert ALGOS["helios"] is ALGOS["spirl"] and issubclass(ALGOS["helios"], HeliosSAC)
    assert HYPERPARAMS_SAMPLER["helios"] is zoo.sample_helios_params
    env = gym.make(ENV, prior=str(prior), episode_steps=6)
    try:
        assert env.action_space.shape == (4,) and env.observation_space.shape == (59,)
        env.reset(seed=0)
        _, _, _, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert info["skill_steps"] == HORIZON and not truncated
        _, _, _, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert truncated  # after 6 env steps: 2 skills
    finally:
        env.close()
    for algo in zoo.ZOO_ALGOS:  # every algorithm key of the packaged files is a HeliosSAC argument
        entry = yaml.safe_load(zoo.config_path(algo).read_text())[ENV]
        extra = set(entry) - set(valid_hyperparam_keys(algo)) - {"env_kwargs", "regularization"}
        assert not extra, extra


def test_a_method_the_registry_marks_zoo_is_an_rl_zoo3_algorithm() -> None:
    """``MethodSpec.zoo``: registering a toy skill method with it, then the plugin, adds it to rl_zoo3."""
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_helios.methods import MethodSpec, register_method, unregister_method
    from sb3_helios.zoo.__main__ import _with_defaults

    assert zoo.ZOO_ALGOS == zoo.zoo_algos() == ("helios", "spirl")
    register_method(MethodSpec("toy_zoo", "sb3_helios.helios_sac:HeliosSAC", "skill", "helios", prior="helios", zoo=True))
    try:
        zoo.register()
        assert zoo.zoo_algos() == ("helios", "spirl", "toy_zoo") and utils.ALGOS["toy_zoo"] is zoo.ZooHeliosSAC
        assert hyperparams_opt.HYPERPARAMS_SAMPLER["toy_zoo"] is zoo.sample_helios_params
        argv = _with_defaults(["train", "--algo", "toy_zoo", "--env", ENV])
        assert argv[-2:] == ["-conf", str(zoo.config_path("toy_zoo"))]  # its own zoo_configs/rl_zoo3/<name>.yml
    finally:
        unregister_method("toy_zoo")
        for table in (utils.ALGOS, hyperparams_opt.HYPERPARAMS_SAMPLER, hyperparams_opt.HYPERPARAMS_CONVERTER):
            table.pop("toy_zoo", None)
    assert "-conf" not in _with_defaults(["train", "--algo", "sac", "--env", ENV])  # not one of the plugin's


def test_sampler_gives_heliossac_arguments() -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    params = zoo.sample_helios_params(study.ask(), 4, 1, {})
    assert set(params) == {"target_divergence", "learning_rate", "temperature_lr", "tau", "batch_size", "gamma"}
    assert 32 <= params["batch_size"] <= 512 and 0.99 <= params["gamma"] < 1 and 1 <= params["target_divergence"] <= 10


def test_rl_zoo3_train_enjoy_optimize(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.helios_sac import HeliosSAC

    conf = tmp_path / "helios.yml"
    conf.write_text(yaml.safe_dump({ENV: TINY}))
    common = ["--algo", "helios", "--env", ENV, "-conf", str(conf), "--seed", "0", "--device", "cpu", "--num-threads", "1"]
    # 12-env-step episodes (4 skills), as --env-kwargs: rl_zoo3 keeps them in args.yml, which enjoy reads
    zoo_cli(["train", *common, "-f", "logs", "--eval-freq", "-1", "--env-kwargs", "episode_steps:12"], prior, tmp_path)
    run = tmp_path / "logs" / "helios" / f"{ENV}_1"
    model = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")  # the plain SB3 API
    assert model.num_timesteps == 30 and model.target_divergence == 5.0
    expected = SkillModel.load(prior)
    obs = torch.randn(3, 59)
    torch.testing.assert_close(model.policy.skill_model.prior_params(obs)[0], expected.prior_params(obs)[0])  # the env's prior
    args = yaml.load((run / ENV / "args.yml").read_text(), Loader=yaml.UnsafeLoader)  # rl_zoo3's record (OrderedDicts)
    assert dict(args)["algo"] == "helios" and "sb3_helios.zoo" in dict(args)["gym_packages"]
    assert model.num_env_steps == 90  # HeliosSAC.learn counts env steps under rl_zoo3 too (30 full 3-step skills)

    out = zoo_cli(["enjoy", "--algo", "helios", "--env", ENV, "-f", "logs", "--exp-id", "1", "-n", "12", "--no-render",
                   "--deterministic", "--device", "cpu"], prior, tmp_path).stdout  # fmt: skip
    assert out.count("Episode Length 4\n") == 3  # 12-step episodes of 3-step skills: enjoy counts skills

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    zoo_cli(["train", *common, "-f", "opt", "-optimize", "--n-trials", "2", "--n-jobs", "1", "--sampler", "random",
             "--pruner", "none", "--n-evaluations", "1", "--eval-episodes", "1", "--storage", storage,
             "--study-name", "helios_tiny", "--no-optim-plots", "--env-kwargs", "episode_steps:12"], prior, tmp_path)  # fmt: skip
    study = optuna.load_study(study_name="helios_tiny", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2 and all("target_divergence" in t.params for t in complete)


def test_the_zoo_refuses_a_missing_or_unreadable_prior_before_rl_zoo3_starts(tmp_path, monkeypatch, capsys) -> None:
    """No rl_zoo3 traceback and no log folder: one line, exit 2, for an unset, missing or foreign HELIOS_PRIOR."""
    from sb3_helios.zoo.__main__ import check_prior

    argv = ["train", "--algo", "helios", "--env", "HeliosKitchenSkill-v0", "-f", str(tmp_path / "logs")]
    monkeypatch.delenv("HELIOS_PRIOR", raising=False)
    (tmp_path / "notes.txt").write_text("not a model")
    for prior, message in ((None, "needs a skill model: set HELIOS_PRIOR"), ("missing.pt", "does not exist"),
                           (str(tmp_path / "notes.txt"), "not a readable skill model")):  # fmt: skip
        if prior is not None:
            monkeypatch.setenv("HELIOS_PRIOR", prior)
        with pytest.raises(SystemExit) as exit_info:
            check_prior(argv)
        err = capsys.readouterr().err.strip()
        assert exit_info.value.code == 2 and err.startswith("error: ") and message in err and "\n" not in err
    monkeypatch.setenv("HELIOS_PRIOR", "missing.pt")  # --env-kwargs prior wins over the variable
    check_prior([*argv, "--env-kwargs", "prior:'kitchen-helios'"])
    check_prior(["train", "--algo", "sac", "--env", "Pendulum-v1"])  # not the skill env: nothing to check
    assert not (tmp_path / "logs").exists()
