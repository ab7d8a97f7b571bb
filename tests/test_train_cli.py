"""`helios-sb3 train`: short real runs on FrankaKitchen-v1 in the RL Zoo layout, resume, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig
from sb3_helios.train import (
    detect_algo_family,
    env_steps_to_calls,
    latest_run_id,
    load_hyperparams,
    parse_key_values,
    read_run_args,
    resolve_hyperparams,
    valid_hyperparam_keys,
)

ENV = "FrankaKitchen-v1"
HORIZON = 3
EPISODE = 30  # env steps per episode (max_episode_steps), a multiple of HORIZON
# Tiny networks and buffers so a run takes seconds; the config's other values stay.
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("prior") / "sm.pt"
    config = SkillNetConfig(hidden_size=16, latent_dim=4, horizon=HORIZON, decoder_layers=1, prior_layers=1)
    SkillModel(59, 9, config).save(path)
    return path


@pytest.fixture(scope="module")
def flat_prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sb3_helios.baselines import FlatActionPrior

    torch.manual_seed(0)
    return FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(tmp_path_factory.mktemp("flat") / "flat_prior.pt")


def train_args(algo: str, logs: Path, prior: Path | None, n: int = 120, *extra: str) -> list[str]:
    args = ["train", "--algo", algo, "-n", str(n), "-f", str(logs), "--seed", "0", "--verbose", "0",
            "--eval-freq", "60", "--eval-episodes", "1", "--env-kwargs", f"max_episode_steps:{EPISODE}",
            "-params", *TINY]  # fmt: skip
    if prior is not None:
        args += ["--prior", str(prior)]
    return args + list(extra)


def test_helios_run_writes_the_rl_zoo_layout(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.helios_sac import HeliosSAC

    assert main(train_args("helios", tmp_path, prior, 120)) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    for name in (f"{ENV}.zip", "best_model.zip", "evaluations.npz", "0.monitor.csv", "progress.csv",
                 f"{ENV}/config.yml", f"{ENV}/args.yml"):  # fmt: skip
        assert (run / name).is_file(), name
    assert not list(run.glob(".*")), "no scratch files left behind"

    # -n counts env steps: 120 env steps = 40 skills of 3.
    model = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    assert model.num_timesteps == 120 // HORIZON
    assert model.num_env_steps == 120
    assert model.learning_starts == 30 // HORIZON  # learning_starts is converted too
    assert model.regularization == "prior" and model.kl_estimator == "mc"  # helios.yml

    config = yaml.safe_load((run / ENV / "config.yml").read_text())
    assert config["n_timesteps"] == 120 and config["batch_size"] == 16 and config["target_divergence"] == 5.0
    args = yaml.safe_load((run / ENV / "args.yml").read_text())
    assert args["algo"] == "helios" and args["seed"] == 0 and args["skill_horizon"] == HORIZON
    assert args["env_kwargs"]["max_episode_steps"] == EPISODE

    # Monitor sits inside the skill wrapper: episode lengths are env steps, with a subtasks column.
    lines = (run / "0.monitor.csv").read_text().splitlines()
    assert lines[1] == "r,l,t,subtasks"
    assert [int(row.split(",")[1]) for row in lines[2:]] == [EPISODE] * 4

    # Eval every 60 env steps = every 20 skills; standard arrays plus subtasks.
    with np.load(run / "evaluations.npz") as evals:
        assert list(evals["timesteps"]) == [20, 40]
        assert evals["results"].shape == evals["ep_lengths"].shape == evals["subtasks"].shape == (2, 1)
        assert (evals["ep_lengths"] == EPISODE).all()
        assert "successes" in evals.files

    # A second run gets the next folder number.
    assert main(train_args("helios", tmp_path, prior, 30, "--eval-freq", "0")) == 0
    assert latest_run_id(tmp_path / "helios", ENV) == 2


@pytest.mark.parametrize("algo", ["spirl", "ssp", "sac"])
def test_variants_run(tmp_path: Path, prior: Path, algo: str) -> None:
    from stable_baselines3 import SAC

    from sb3_helios.helios_sac import HeliosSAC

    n = 60
    assert main(train_args(algo, tmp_path, prior if algo != "sac" else None, n)) == 0
    zip_path = tmp_path / algo / f"{ENV}_1" / f"{ENV}.zip"
    if algo == "sac":
        model = SAC.load(zip_path, device="cpu")
        assert not isinstance(model, HeliosSAC)
        assert model.num_timesteps == n  # flat: one agent step per env step
        assert model.action_space.shape == (9,)
    else:
        model = HeliosSAC.load(zip_path, device="cpu")
        assert model.num_timesteps == n // HORIZON
        assert model.action_space.shape == (4,)
        # spirl: the reference's 10-sample MC KL, as helios; ssp has no KL (entropy), the constructor's default
        expected = {"spirl": ("prior", "mc"), "ssp": ("entropy", "mc")}[algo]
        assert (model.regularization, model.kl_estimator) == expected


def test_flat_prior_run_is_a_flat_family(tmp_path: Path, flat_prior: Path) -> None:
    from sb3_helios.baselines import FlatActionPrior, FlatPriorSAC

    assert main(train_args("flat_prior", tmp_path, flat_prior, 60)) == 0
    run = tmp_path / "flat_prior" / f"{ENV}_1"
    zip_path = run / f"{ENV}.zip"
    assert detect_algo_family(zip_path) == "flat_prior"  # raw env, no skill wrapper, no DPM
    model = FlatPriorSAC.load(zip_path, device="cpu")
    assert model.num_timesteps == model.num_env_steps == 60  # one agent step per env step
    assert model.action_space.shape == (9,) and model.learning_starts == 30
    assert (model.target_divergence, model.kl_estimator) == (1.0, "mc")  # zoo_configs/flat_prior.yml
    # The frozen prior in the zip is the one of --prior.
    expected = FlatActionPrior.load(flat_prior)
    obs = torch.randn(4, 59)
    torch.testing.assert_close(model.flat_prior(obs)[0], expected(obs)[0])
    with np.load(run / "evaluations.npz") as evals:
        assert list(evals["timesteps"]) == [60] and (evals["ep_lengths"] == EPISODE).all()
    args = yaml.safe_load((run / ENV / "args.yml").read_text())
    assert args["skill_horizon"] == 1 and args["prior"].startswith("../")  # relative to args.yml's folder
    assert read_run_args(run / ENV / "args.yml")["prior"] == str(flat_prior.resolve())
    # -i continues it without --prior, in a new run folder.
    assert main(train_args("flat_prior", tmp_path, None, 30, "-i", str(zip_path), "--eval-freq", "0")) == 0
    assert FlatPriorSAC.load(tmp_path / "flat_prior" / f"{ENV}_2" / f"{ENV}.zip").num_timesteps == 90
    # A flat-prior zip is no skill-space model, and a skill model is no flat prior.
    assert main(train_args("helios", tmp_path, None, 30, "-i", str(zip_path))) == 2


def test_bc_clones_once_then_fine_tunes(tmp_path: Path, kitchen_dataset, monkeypatch: pytest.MonkeyPatch) -> None:
    import sb3_helios.baselines as baselines
    from sb3_helios.baselines import BCSAC

    bc = ["-params", *TINY, "bc_epochs:2", "bc_batch_size:32"]  # a second -params replaces the first
    argv = train_args("bc", tmp_path, None, 60, "--dataset", str(kitchen_dataset.path), "--save-freq", "30", *bc)
    assert main(argv) == 0
    run = tmp_path / "bc" / f"{ENV}_1"
    assert detect_algo_family(run / f"{ENV}.zip") == "sac"  # a BCSAC zip is an SB3 SAC zip
    model = BCSAC.load(run / f"{ENV}.zip", device="cpu")
    assert model.num_timesteps == 60 and model.policy_warmup
    assert model.bc_info["n_steps"] == 24 + 30 + 18 + 26 and len(model.bc_info["loss_history"]) == 2
    assert yaml.safe_load((run / ENV / "args.yml").read_text())["dataset"].startswith("../")  # relative to the file
    assert read_run_args(run / ENV / "args.yml")["dataset"] == str(kitchen_dataset.path.resolve())
    assert yaml.safe_load((run / ENV / "config.yml").read_text())["bc_epochs"] == 2

    # -i and --resume continue the cloned policy: no second cloning.
    def no_cloning(*args, **kwargs):
        raise AssertionError("the actor was cloned again")

    monkeypatch.setattr(baselines, "make_bc_model", no_cloning)
    (run / f"{ENV}.zip").unlink()  # as if the run had crashed after its last checkpoint
    assert main(["train", "--algo", "bc", "-f", str(tmp_path), "--resume", "-n", "90", "--verbose", "0"]) == 0
    resumed = BCSAC.load(run / f"{ENV}.zip", device="cpu")
    assert resumed.num_timesteps == 90 and resumed.bc_info == model.bc_info
    assert main(train_args("bc", tmp_path, None, 30, "-i", str(run / f"{ENV}.zip"), "--eval-freq", "0")) == 0
    assert BCSAC.load(tmp_path / "bc" / f"{ENV}_2" / f"{ENV}.zip").num_timesteps == 120


def test_resume_continues_the_latest_run_with_its_replay_buffer(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.common.machine import read_machine_records
    from sb3_helios.helios_sac import HeliosSAC

    first = train_args("helios", tmp_path, prior, 60, "--save-freq", "30", "--save-replay-buffer")
    assert main(first) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    assert sorted(p.name for p in run.glob("rl_model_*_steps.zip")) == ["rl_model_10_steps.zip", "rl_model_20_steps.zip"]
    # Only the newest checkpoint buffer is kept (each can be large).
    assert [p.name for p in run.glob("rl_model_replay_buffer_*")] == ["rl_model_replay_buffer_20_steps.pkl"]
    # Simulate a crash after the last checkpoint: no final model.
    (run / f"{ENV}.zip").unlink()
    (run / "replay_buffer.pkl").unlink()
    with np.load(run / "evaluations.npz") as evals:
        n_evals = len(evals["timesteps"])
    n_log_rows = len((run / "progress.csv").read_text().splitlines())

    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "-n", "120", "--verbose", "0"]) == 0
    assert latest_run_id(tmp_path / "helios", ENV) == 1  # same folder
    model = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    assert model.num_timesteps == 40  # topped up to the new budget of 120 env steps
    assert model.num_env_steps == 120
    model.load_replay_buffer(run / "replay_buffer.pkl")
    # The checkpoint's transitions were restored: SB3 calls callbacks before it stores a step's
    # transition, so the buffer saved at skill 20 holds 19; 20 more were added after resuming.
    assert model.replay_buffer.size() == 19 + 20
    with np.load(run / "evaluations.npz") as evals:
        assert len(evals["timesteps"]) > n_evals  # earlier evaluations kept, new ones appended
        assert list(evals["timesteps"][:n_evals]) == [20]
    assert yaml.safe_load((run / ENV / "args.yml").read_text())["n_timesteps"] == 120
    # Each part of the run records the machine it ran on, from the agent step it started at.
    assert [entry["agent_steps"] for entry in read_machine_records(run / ENV)] == [0, 20]
    # The SB3 log continues the earlier one (one header, more rows).
    log = (run / "progress.csv").read_text().splitlines()
    assert len(log) > n_log_rows and sum(line.startswith("time/") or ",time/" in line for line in log) == 1
    # Episodes appended to the monitor file, after its single header.
    monitor = (run / "0.monitor.csv").read_text().splitlines()
    assert monitor.count("r,l,t,subtasks") == 1 and len(monitor) == 2 + 120 // EPISODE

    # The run is complete: resuming again is refused with a one-line reason.
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "0"]) == 2

    # -i continues a zip in a new run folder, for -n more env steps.
    cont = train_args("helios", tmp_path, None, 30, "-i", str(run / f"{ENV}.zip"), "--eval-freq", "0")
    assert main(cont) == 0
    assert HeliosSAC.load(tmp_path / "helios" / f"{ENV}_2" / f"{ENV}.zip").num_timesteps == 40 + 10


@pytest.mark.parametrize("refill", ["warmup", "policy"])
def test_extending_a_run_without_its_replay_buffer_refills_it_before_training(
    tmp_path: Path, prior: Path, refill: str
) -> None:
    from sb3_helios.helios_sac import HeliosSAC

    assert main(train_args("helios", tmp_path, prior, 60, "--eval-freq", "0")) == 0  # no replay buffer saved
    run = tmp_path / "helios" / f"{ENV}_1"
    before = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    # learning_starts:30 env steps = 10 skills; SB3 trains after each skill once num_timesteps > 10.
    assert (before.num_timesteps, before.learning_starts, before._n_updates) == (20, 10, 10)

    assert (
        main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "-n", "120", "--verbose", "0", "--refill", refill])
        == 0
    )
    after = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    assert after.policy_refill == (refill == "policy")  # which actions refilled it: test_helios_sac.py
    # A warm-up of max(learning_starts, batch_size) = 16 skills refills the empty buffer, so only
    # skills 37-40 train; without it SB3 would train on all 20 new skills from a 1-transition buffer.
    assert after.num_timesteps == 40 and after.learning_starts == 20 + 16
    assert after._n_updates == 10 + 4


def test_an_unknown_refill_is_a_clear_error(tmp_path: Path) -> None:
    from sb3_helios.benchmark import run_learning_benchmark
    from sb3_helios.train import train

    with pytest.raises(HeliosError, match="--refill must be one of policy, warmup; got 'prior'"):
        train("sac", refill="prior", log_folder=tmp_path)
    with pytest.raises(HeliosError, match="--refill must be one of policy, warmup; got 'prior'"):
        run_learning_benchmark(tmp_path / "bench", ["sac"], [0], 100, refill="prior")
    assert not list(tmp_path.iterdir())  # nothing written


def test_hyperparameter_parsing_and_units() -> None:
    assert parse_key_values(["learning_rate:1e-3", "train_freq:[1, 'episode']", "ent_coef:auto_0.1"]) == {
        "learning_rate": 1e-3, "train_freq": [1, "episode"], "ent_coef": "auto_0.1",
    }  # fmt: skip
    hp = load_hyperparams("helios", ENV)
    assert hp["n_timesteps"] == 1.5e6 and hp["batch_size"] == 256 and hp["learning_starts"] == 50_000
    resolved = resolve_hyperparams(hp, horizon=10)
    assert resolved.total_timesteps == 150_000  # 1.5M env steps = 150k skills
    assert resolved.algo_kwargs["learning_starts"] == 5_000
    assert resolved.algo_kwargs["policy_kwargs"] == {"net_arch": {"qf": [256] * 6}}
    assert resolved.wrapper_kwargs == {"latent_bound": 2.0}
    # Callback periods: calls of n_envs skills of L env steps.
    assert env_steps_to_calls(25_000, 10, 1) == 2_500 and env_steps_to_calls(25_000, 10, 4) == 625
    assert env_steps_to_calls(5, 10, 1) == 1 and env_steps_to_calls(0, 10, 1) == -1
    for algo in ("helios", "spirl", "ssp", "flat_prior", "bc", "sac"):
        assert set(load_hyperparams(algo, ENV)) <= set(valid_hyperparam_keys(algo))
    assert "latent_bound" not in valid_hyperparam_keys("sac")
    assert "bc_epochs" in valid_hyperparam_keys("bc") and "bc_epochs" not in valid_hyperparam_keys("sac")
    assert "target_divergence" in valid_hyperparam_keys("flat_prior") and "prior" not in valid_hyperparam_keys("flat_prior")
    with pytest.raises(HeliosError, match="valid keys"):
        load_hyperparams("helios", ENV, overrides={"batchsize": 8})


def bad_inputs(tmp_path: Path, prior: Path) -> dict[str, tuple[list[str], str]]:
    wrong_dims = tmp_path / "wrong.pt"
    SkillModel(30, 9, SkillNetConfig(hidden_size=8, latent_dim=2, horizon=2, decoder_layers=1, prior_layers=1)).save(
        wrong_dims
    )
    not_a_model = tmp_path / "notes.pt"
    not_a_model.write_text("hello")
    bad_conf = tmp_path / "conf.yml"
    bad_conf.write_text(f"{ENV}:\n  n_timesteps: 100\n  learning_rte: 0.1\n")
    base = ["train", "-f", str(tmp_path / "logs"), "--verbose", "0"]
    return {
        "prior dims": (base + ["--algo", "helios", "--prior", str(wrong_dims), "-n", "100"], "obs_dim=30"),
        "not a skill model": (base + ["--algo", "helios", "--prior", str(not_a_model), "-n", "100"], "skill model"),
        "missing prior": (base + ["--algo", "ssp", "-n", "100"], "needs --prior"),
        "unknown algo": (base + ["--algo", "ppo", "-n", "100"], "unknown algo 'ppo'"),
        "unknown env": (base + ["--algo", "sac", "--env", "NoSuchEnv-v0", "-n", "100"], "unknown env id"),
        "unknown key": (base + ["--algo", "sac", "-params", "batchsize:8"], "unknown hyperparameter(s) ['batchsize']"),
        "unknown key in -conf": (base + ["--algo", "sac", "-conf", str(bad_conf)], "learning_rte"),
        "-n below one skill": (base + ["--algo", "helios", "--prior", str(prior), "-n", "2"], "smaller than one skill"),
        "bad task": (base + ["--algo", "sac", "--tasks", "dishes"], "unknown kitchen task"),
        "resume without runs": (base + ["--algo", "sac", "--resume"], "nothing to resume"),
        "-i not a zip": (base + ["--algo", "sac", "-i", str(not_a_model)], "not a Stable-Baselines3 model zip"),
        "missing flat prior": (base + ["--algo", "flat_prior", "-n", "100"], "needs --prior FLAT_PRIOR.pt"),
        "skill model as flat prior": (
            base + ["--algo", "flat_prior", "--prior", str(prior), "-n", "100"],
            "it is a skill model",
        ),
        "bc without dataset": (base + ["--algo", "bc", "-n", "100"], "needs --dataset"),
        "bc key for sac": (base + ["--algo", "sac", "-params", "bc_epochs:3"], "unknown hyperparameter(s) ['bc_epochs']"),
        "prior for sac": (base + ["--algo", "sac", "--prior", str(prior), "-n", "100"], "uses no prior"),
        "unknown refill": (base + ["--algo", "sac", "--refill", "prior"], "--refill must be one of policy, warmup"),
        "temperature_lr not a number": (
            base + ["--algo", "helios", "--prior", str(prior), "-n", "100", "-params", "temperature_lr:fast"],
            "temperature_lr must be a number > 0",
        ),
    }


@pytest.mark.parametrize(
    "case", ["prior dims", "not a skill model", "missing prior", "unknown algo", "unknown env", "unknown key",
             "unknown key in -conf", "-n below one skill", "bad task", "resume without runs", "-i not a zip",
             "missing flat prior", "skill model as flat prior", "bc without dataset", "bc key for sac", "prior for sac",
             "unknown refill", "temperature_lr not a number"],
)  # fmt: skip
def test_bad_input_is_a_one_line_error(tmp_path: Path, prior: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv, message = bad_inputs(tmp_path, prior)[case]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    # Nothing half-made: no run folder for a run that never started.
    assert not list((tmp_path / "logs").rglob(f"{ENV}_*"))


def test_sigterm_saves_the_run_like_ctrl_c_and_resume_finishes_it(tmp_path: Path, prior: Path) -> None:
    import os
    import signal

    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_helios.common.io import Terminated
    from sb3_helios.helios_sac import HeliosSAC
    from sb3_helios.train import train

    class KillAt(BaseCallback):
        """Sends this process SIGTERM at agent step ``at`` (``kill <pid>`` mid-run)."""

        def __init__(self, at: int) -> None:
            super().__init__()
            self.at = at

        def _on_step(self) -> bool:
            if self.num_timesteps == self.at:
                os.kill(os.getpid(), signal.SIGTERM)
            return True

    before = signal.getsignal(signal.SIGTERM)
    tiny = parse_key_values(TINY)  # the CLI runs' tiny settings, as train() gets them from -params
    with pytest.raises(Terminated):
        train("helios", prior=prior, n_timesteps=120, seed=0, hyperparams=tiny, eval_freq=0, log_folder=tmp_path,
              env_kwargs={"max_episode_steps": EPISODE}, save_replay_buffer=True, verbose=0, callback=KillAt(13))  # fmt: skip
    assert signal.getsignal(signal.SIGTERM) is before
    run = tmp_path / "helios" / f"{ENV}_1"
    saved = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    assert saved.num_timesteps == 13  # the step it was killed at, of 40 skills
    assert (run / "replay_buffer.pkl").is_file()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "0"]) == 0
    assert HeliosSAC.load(run / f"{ENV}.zip", device="cpu").num_timesteps == 40


def test_overlap_flag_trains_the_same_budget_and_saves_a_plain_model(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.helios_sac import HeliosSAC

    n = 120
    assert main(train_args("helios", tmp_path, prior, n, "--overlap")) == 0
    model = HeliosSAC.load(tmp_path / "helios" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    assert type(model) is HeliosSAC and model.num_timesteps == n // HORIZON and model.num_env_steps == n
    assert model._n_updates > 0  # it trained, with the env stepped in a worker process
