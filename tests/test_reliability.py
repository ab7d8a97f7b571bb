"""Reliability: bad input is one line before any work, artifacts are checked by content,
interrupted runs resume on their own schedule, and the benchmark survives a signal race.

Real FrankaKitchen-v1, tiny budgets and networks (seconds per run).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from sb3_helios.cli import main
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

ENV = "FrankaKitchen-v1"
HORIZON = 3
EPISODE = 30
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]
TINY_PRETRAIN = """\
data: {obs_dim: 6, action_dim: 2}
net: {hidden_size: 16, latent_dim: 2, horizon: 5, prior_layers: 1, decoder_layers: 1}
optim: {batch_size: 16, epochs: 1, steps_per_epoch: 3}
dpm: {enabled: false}
plots: {enabled: false}
"""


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


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, prior: Path) -> Path:
    """A finished tiny helios run (its zip is the model of the evaluate / -i cases)."""
    logs = tmp_path_factory.mktemp("trained")
    assert main(train_args("helios", logs, prior, 60, "--eval-freq", "0")) == 0
    return logs / "helios" / f"{ENV}_1" / f"{ENV}.zip"


def train_args(algo: str, logs: Path, prior: Path | None, n: int = 120, *extra: str) -> list[str]:
    args = ["train", "--algo", algo, "-n", str(n), "-f", str(logs), "--seed", "0", "--verbose", "0",
            "--eval-freq", "30", "--eval-episodes", "1", "--env-kwargs", f"max_episode_steps:{EPISODE}",
            "-params", *TINY]  # fmt: skip
    if prior is not None:
        args += ["--prior", str(prior)]
    return args + list(extra)


def one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str], expected: str, notes: int = 0) -> None:
    """``main(argv)`` exits 2 with one ``error:`` line holding ``expected`` (after at most ``notes`` lines of ``note:``,
    which a process prints once)."""
    capsys.readouterr()
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert 1 <= len(err) <= notes + 1 and all(line.startswith("note: ") for line in err[:-1]), err
    assert err[-1].startswith("error: ") and expected in err[-1], err


def no_gpu() -> bool:
    return not torch.cuda.is_available()


# --------------------------------------------------------------------------- 1. bad input, one line, no work done
TRAIN_CASES = {
    "negative seed": (["--seed", "-1"], "--seed must be between 0"),
    "unknown device": (["--device", "gpu"], "unknown --device 'gpu'"),
    "unknown env kwarg": (
        ["--env-kwargs", "max_episode_steps:30", "episode_steps:30"],
        "unknown --env-kwargs key(s) ['episode_steps']",
    ),
    "negative learning rate": (["-params", *TINY, "learning_rate:-1"], "learning_rate must be a number > 0"),
    "batch_size not a number": (["-params", *TINY, "batch_size:abc"], "batch_size must be a whole number >= 1"),
    "gamma above 1": (["-params", *TINY, "gamma:1.5"], "gamma must be a number in (0, 1]"),
    "zero buffer": (["-params", *TINY, "buffer_size:0"], "buffer_size must be a whole number >= 1"),
    "tau zero": (["-params", *TINY, "tau:0"], "tau must be a number in (0, 1]"),
    "negative eval freq": (["--eval-freq", "-5"], "--eval-freq must be a whole number"),
    "negative save freq": (["--save-freq", "-30"], "--save-freq must be a whole number"),
}


@pytest.mark.parametrize("case", sorted(TRAIN_CASES))
def test_bad_train_input_is_one_line_before_any_work(tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    extra, expected = TRAIN_CASES[case]
    logs = tmp_path / "logs"
    one_line_error(train_args("sac", logs, None, 60, *extra), capsys, expected)
    assert not logs.exists()  # no run folder, not even the log folder


@pytest.mark.skipif(not no_gpu(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_refused_by_train_as_by_pretrain(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one_line_error(train_args("sac", tmp_path / "logs", None, 60, "--device", "cuda"), capsys, "no CUDA GPU is available")
    one_line_error(["pretrain", "--out", str(tmp_path / "p"), "--device", "cuda", "--dataset", "x"], capsys, "no CUDA GPU")
    assert not list(tmp_path.iterdir())


def test_output_paths_that_are_files_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          trained: Path) -> None:  # fmt: skip
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    one_line_error(train_args("sac", a_file, None, 60), capsys, "is a file, not a directory")
    one_line_error(train_args("sac", a_file / "sub", None, 60), capsys, "which is a file")
    one_line_error(["pretrain", "--out", str(a_file), "--dataset", "x"], capsys, "is a file, not a directory")
    one_line_error(["bench", "--out", str(a_file), "--methods", "sac", "-n", "100"], capsys, "is a file, not a directory")
    one_line_error(["evaluate", str(trained), "--json", str(tmp_path)], capsys, "is a directory; pass a file path")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def read_only_dir(tmp_path: Path) -> Path:
    """A place no file can be made in: /sys as root (whom chmod does not stop), a chmod 555 folder otherwise."""
    if os.geteuid() == 0:
        return Path("/sys") / "sb3_helios_reliability"
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    return folder / "sub"


def test_a_read_only_output_place_is_a_one_line_error_for_every_command(tmp_path: Path, trained: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    ro = read_only_dir(tmp_path)
    one_line_error(train_args("sac", ro, None, 60), capsys, "cannot be written")
    one_line_error(["pretrain", "--out", str(ro), "--dataset", "x"], capsys, "cannot be written")
    one_line_error(["bench", "--out", str(ro), "--methods", "sac", "-n", "100"], capsys, "cannot be written")
    one_line_error(["evaluate", str(trained), "--episodes", "1", "--json", str(ro / "e.json")], capsys, "cannot be written")


def test_bad_evaluate_and_bench_input_is_one_line(tmp_path: Path, trained: Path, flat_prior: Path, prior: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    one_line_error(["evaluate", str(trained), "--seed", "-2"], capsys, "--seed must be between 0")
    one_line_error(["evaluate", str(trained), "--device", "tpu"], capsys, "unknown --device 'tpu'")
    one_line_error(["evaluate", str(trained), "--env-kwargs", "foo:1"], capsys, "unknown --env-kwargs key(s) ['foo']")
    out = tmp_path / "bench"
    bench = ["bench", "--out", str(out), "--methods", "sac", "-n", "100"]
    one_line_error(bench + ["--device", "gpu"], capsys, "unknown --device 'gpu'")
    one_line_error(bench + ["--env-kwargs", "foo:1"], capsys, "unknown --env-kwargs key(s) ['foo']")
    one_line_error(bench + ["-params", "gamma:2"], capsys, "sac: hyperparameter gamma must be a number in (0, 1]")
    # A wrong kind of prior is refused up front (the report used to crash with a KeyError).
    helios = ["bench", "--out", str(out), "--methods", "helios", "-n", "100"]
    one_line_error(helios + ["--prior-helios", str(flat_prior)], capsys, "--prior-helios: ")
    one_line_error(helios + ["--prior-helios", str(prior)], capsys, "without a DPM (a SPIRL prior)")
    one_line_error(["bench", "--out", str(out), "--methods", "flat_prior", "-n", "100", "--prior-flat", str(prior)], capsys,
                   "--prior-flat: ")  # fmt: skip
    assert not out.exists()


# --------------------------------------------------------------------------- 2. artifacts checked by content
def overwrite_middle(path: Path, count: int = 16) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes((b ^ 0xFF) for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def test_a_zip_with_overwritten_bytes_is_refused_by_content(tmp_path: Path, trained: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    damaged = tmp_path / "damaged.zip"
    shutil.copy(trained, damaged)
    overwrite_middle(damaged)
    one_line_error(["evaluate", str(damaged), "--episodes", "1"], capsys, "is damaged")
    one_line_error(train_args("helios", tmp_path / "logs", None, 30, "-i", str(damaged)), capsys, "is damaged")
    assert not (tmp_path / "logs").exists()


def test_a_truncated_dataset_is_a_one_line_error(
    tmp_path: Path, synthetic_dataset, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(synthetic_dataset.path, copy)
    (h5,) = copy.rglob("*.hdf5")
    with open(h5, "r+b") as handle:
        handle.truncate(h5.stat().st_size // 2)
    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)
    one_line_error(["pretrain", "--dataset", str(copy), "--out", str(tmp_path / "p"), "--config", str(config),
                    "--no-progress"], capsys, "cannot be read")  # fmt: skip
    assert not (tmp_path / "p").exists()


def test_resume_with_a_truncated_replay_buffer_is_a_one_line_error(tmp_path: Path, prior: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    assert main(train_args("helios", tmp_path, prior, 60, "--save-replay-buffer", "--eval-freq", "0")) == 0
    buffer = tmp_path / "helios" / f"{ENV}_1" / "replay_buffer.pkl"
    with open(buffer, "r+b") as handle:
        handle.truncate(buffer.stat().st_size // 2)
    one_line_error(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "-n", "90", "--verbose", "0"], capsys,
                   "replay buffer")  # fmt: skip


def test_a_truncated_newest_checkpoint_falls_back_to_the_previous_one(tmp_path: Path, prior: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    from sb3_helios.helios_sac import HeliosSAC

    assert main(train_args("helios", tmp_path, prior, 90, "--save-freq", "30", "--eval-freq", "0")) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    (run / f"{ENV}.zip").unlink()  # a crash after the last checkpoint ...
    newest = run / "rl_model_30_steps.zip"
    with open(newest, "r+b") as handle:  # ... whose file was cut short (a full disk, a copy)
        handle.truncate(newest.stat().st_size // 2)
    capsys.readouterr()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "0"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: skipping damaged snapshot") and "rl_model_20_steps.zip" in err[0], err
    assert HeliosSAC.load(run / f"{ENV}.zip", device="cpu").num_timesteps == 30


# --------------------------------------------------------------------------- 3. pretrain --resume / --force
def test_pretrain_resume_defaults_to_the_runs_dataset_and_force_keeps_the_old_model(
    tmp_path: Path, synthetic_dataset, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sb3_helios.domains as domains
    import sb3_helios.skills.pretrain as pretrain_module

    def no_default(*args, **kwargs):
        raise AssertionError("the default dataset was built")

    monkeypatch.setattr(domains.DomainSpec, "collect", no_default)
    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)
    out = tmp_path / "p"
    assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(out), "--config", str(config),
                 "--no-progress"]) == 0  # fmt: skip
    # --resume without --dataset: the run's own data, as its config and seed.
    assert main(["pretrain", "--out", str(out), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 2
    old_model = (out / "skill_model.pt").read_bytes()

    # --force: the old skill_model.pt stays until the new one is written.
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pretrain_module, "_write_metrics", interrupted)
    assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(out), "--config", str(config),
                 "--force", "--no-progress"]) == 130  # fmt: skip
    assert (out / "skill_model.pt").read_bytes() == old_model


# --------------------------------------------------------------------------- 4. train --resume keeps the run's schedule
class KillAt:
    """A callback sending this process SIGTERM at agent step ``at`` (``kill <pid>`` between two grid points)."""

    def __new__(cls, at: int):  # built lazily: SB3's BaseCallback
        from stable_baselines3.common.callbacks import BaseCallback

        class _KillAt(BaseCallback):
            def _on_step(self) -> bool:
                if self.num_timesteps == at:
                    os.kill(os.getpid(), signal.SIGTERM)
                return True

        return _KillAt()


def test_resume_after_sigterm_keeps_the_evaluation_and_checkpoint_grid_and_the_buffer(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.common.io import Terminated
    from sb3_helios.helios_sac import HeliosSAC
    from sb3_helios.train import parse_key_values, train

    # 120 env steps = 40 skills; evaluation and checkpoint every 30 env steps = 10 skills; killed at 13.
    with pytest.raises(Terminated):
        train("helios", prior=prior, n_timesteps=120, seed=0, hyperparams=parse_key_values(TINY), eval_freq=30,
              eval_episodes=1, save_freq=30, log_folder=tmp_path, env_kwargs={"max_episode_steps": EPISODE}, verbose=0,
              callback=KillAt(13))  # fmt: skip
    run = tmp_path / "helios" / f"{ENV}_1"
    # The README: SIGTERM saves the replay buffer (without --save-replay-buffer too).
    assert (run / "replay_buffer.pkl").is_file()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "0"]) == 0
    with np.load(run / "evaluations.npz") as evals:
        assert list(evals["timesteps"]) == [10, 20, 30, 40]  # not 10, 23, 33 (off the grid), final one missing
    assert sorted(int(p.name.split("_")[2]) for p in run.glob("rl_model_*_steps.zip")) == [10, 20, 30, 40]
    model = HeliosSAC.load(run / f"{ENV}.zip", device="cpu")
    assert model.num_timesteps == 40
    # The finished run saved no buffer (not asked to): the interrupt's is gone, no later resume loads it.
    assert not (run / "replay_buffer.pkl").exists()


def test_resume_refuses_settings_other_than_the_runs(tmp_path: Path, prior: Path, flat_prior: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    assert main(train_args("helios", tmp_path, prior, 60, "--save-freq", "30", "--eval-freq", "0")) == 0
    (tmp_path / "helios" / f"{ENV}_1" / f"{ENV}.zip").unlink()
    resume = ["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "-n", "90", "--verbose", "0"]
    one_line_error(resume + ["--seed", "5"], capsys, "--seed 5 (the run's: 0)")
    one_line_error(resume + ["-params", "batch_size:32"], capsys, "-params batch_size:32 (the run's: 16)")
    other = tmp_path / "other.pt"
    shutil.copy(prior, other)
    one_line_error(resume + ["--prior", str(other)], capsys, "--prior")
    # The run's own values are no mismatch.
    assert main(resume + ["--seed", "0", "--prior", str(prior), "-params", "batch_size:16"]) == 0


# --------------------------------------------------------------------------- 5. bench
def _ppid(pid: int) -> int | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] == "Z" else int(fields[1])


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_bench_sigint_to_the_parent_a_moment_before_its_workers_saves_the_running_runs(tmp_path: Path) -> None:
    """``timeout -s INT`` signals its child (the bench), then the child's process group (the workers
    and the bench again). The runs used to be lost (no zip) and the bench to hang."""
    from sb3_helios.train import zip_data

    out = tmp_path / "race"
    command = [sys.executable, "-m", "sb3_helios.cli", "bench", "--out", str(out), "--methods", "sac", "--seeds", "0", "1",
               "-n", "30000", "--workers", "2", "--eval-freq", "10000", "--eval-episodes", "1", "--checkpoint-freq",
               "10000", "--env-kwargs", "max_episode_steps:30", "--verbose", "0", "-params", "learning_starts:20",
               "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    runs = [out / "runs" / "sac" / f"seed_{s}" / "sac" / f"{ENV}_1" for s in (0, 1)]
    try:
        deadline = time.monotonic() + 180
        while not all((r / "0.monitor.csv").is_file() and len((r / "0.monitor.csv").read_text().splitlines()) > 4
                      for r in runs):  # fmt: skip
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Bad file descriptor" not in stderr
    for run in runs:
        assert 0 < zip_data(run / f"{ENV}.zip")["num_timesteps"] < 30000
        assert (run / "replay_buffer.pkl").is_file()  # resumed where it stopped, not from 0


def test_a_failed_bench_binds_no_settings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_helios.benchmark import SETTINGS_NAME, check_settings

    out = tmp_path / "bench"
    bad_prior = tmp_path / "bad.pt"
    bad_prior.write_text("not a prior")
    one_line_error(["bench", "--out", str(out), "--methods", "helios", "-n", "100", "--prior-helios", str(bad_prior)],
                   capsys, "--prior-helios")  # fmt: skip
    one_line_error(["bench", "--out", str(out), "--methods", "spirl", "-n", "100", "--pretrain-params", "optim.batchsize:8"],
                   capsys, "the spirl prior's pretrain config (--pretrain-params or spirl)")  # fmt: skip
    assert not (out / SETTINGS_NAME).exists()
    # A bench.yml left by a call that made nothing (an older version, a crash) does not bind the next call.
    out.mkdir()
    check_settings(out, {"dataset": "a", "methods": ["sac"], "seeds": [0]})
    check_settings(out, {"dataset": "b", "methods": ["sac"], "seeds": [0]})
    assert yaml.safe_load((out / SETTINGS_NAME).read_text())["dataset"] == "b"


# --------------------------------------------------------------------------- 6. what a user notices
def test_no_import_notices_and_no_checker_warnings(tmp_path: Path, prior: Path) -> None:
    env = dict(os.environ, PYTHONWARNINGS="default")
    for argv in (["--version"], ["--help"]):
        proc = subprocess.run([sys.executable, "-m", "sb3_helios.cli", *argv], capture_output=True, text=True, env=env)
        assert proc.returncode == 0 and "Adroit" not in proc.stderr + proc.stdout
    proc = subprocess.run([sys.executable, "-m", "sb3_helios.cli", *train_args("helios", tmp_path, prior, 60)],
                          capture_output=True, text=True, env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr.strip() == "", proc.stderr  # neither the Adroit notice nor Gymnasium's checker warnings


def test_a_run_that_ends_within_the_warm_up_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(train_args("sac", tmp_path, None, 60, "--eval-freq", "0", "-params", *TINY, "learning_starts:90")) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ") and "never trained" in err[0], err


def test_atomic_files_get_the_umask_mode_and_leftovers_are_cleaned(tmp_path: Path, prior: Path) -> None:
    from sb3_helios.common.io import atomic_write_text

    umask = os.umask(0o022)
    try:
        atomic_write_text("x", tmp_path / "a.txt")
        assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(umask)
    assert main(train_args("helios", tmp_path, prior, 60, "--save-freq", "30", "--eval-freq", "0")) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    assert (run / f"{ENV}.zip").stat().st_mode & 0o777 == (run / "0.monitor.csv").stat().st_mode & 0o777
    # Leftovers of interrupted atomic writes: a dead writer's (pid in the name), an old mkstemp one.
    dead = run / f".{ENV}.zip.999999999.0badc0de.tmp"
    old = run / ENV / ".args.yml.k3j_x9z2.tmp"
    for leftover in (dead, old):
        leftover.write_text("partial")
    os.utime(old, (time.time() - 3600, time.time() - 3600))
    (run / f"{ENV}.zip").unlink()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "-n", "90", "--verbose", "0"]) == 0
    assert not dead.exists() and not old.exists()


class _InterruptWhilePickled:
    """An object that sends its own process ``signum`` while ``torch.save`` pickles it: a stop mid-write."""

    def __init__(self, signum: int) -> None:
        self.signum = signum

    def __reduce__(self) -> tuple:
        os.kill(os.getpid(), self.signum)
        time.sleep(0.05)  # the handler runs here, inside the writer, unless the write holds it
        return (int, (self.signum,))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_during_an_atomic_torch_save_lands_the_file_then_stops(tmp_path: Path, signum: int) -> None:
    """Seen in CI: a Ctrl-C inside a checkpoint's ``torch.save`` came out as torch's "unexpected pos" RuntimeError."""
    from sb3_helios.common.io import atomic_torch_save, check_torch_file, terminate_as_interrupt

    path = tmp_path / "state.pt"
    with pytest.raises(KeyboardInterrupt), terminate_as_interrupt():
        atomic_torch_save({"weights": torch.arange(100_000), "stop": _InterruptWhilePickled(signum)}, path)
    check_torch_file(path, "state", "no fix: the file must be whole")
    assert torch.load(path, weights_only=False)["stop"] == signum
    assert [p.name for p in tmp_path.iterdir()] == ["state.pt"]


def test_a_held_stop_waits_for_nested_writes_and_a_late_second_ctrl_c_stops_at_once(tmp_path: Path, monkeypatch) -> None:
    import sb3_helios.common.io as io_module
    from sb3_helios.common.io import atomic_write_text, deferred_interrupts, terminate_as_interrupt

    # Nested blocks (a checkpoint's buffer, then its zip): a stop inside the first waits for the second.
    written = []
    with pytest.raises(KeyboardInterrupt), terminate_as_interrupt(), deferred_interrupts():
        with io_module.atomic_path(tmp_path / "buffer.pkl") as tmp:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            tmp.write_text("buffer")
        atomic_write_text("zip", tmp_path / "model.zip")
        written.append("both")
    assert written == ["both"] and (tmp_path / "model.zip").read_text() == "zip"
    # The save a stop makes: a Ctrl-C past the grace period stops it at once, its file left unwritten.
    monkeypatch.setattr(io_module, "REPEAT_GRACE_S", 0.05)
    old = signal.signal(signal.SIGINT, io_module.ignore_repeated_signals())
    try:
        time.sleep(0.1)
        with pytest.raises(KeyboardInterrupt, match="second interrupt"):
            with io_module.atomic_path(tmp_path / "hung.zip") as tmp:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                written.append("after the second Ctrl-C")
    finally:
        signal.signal(signal.SIGINT, old)
    assert written == ["both"] and not (tmp_path / "hung.zip").exists()
    # An ignored signal stays ignored inside and after the block.
    old = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with deferred_interrupts():
            assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["buffer.pkl", "model.zip"]


# --------------------------------------------------------------------------- 7. counts, levels, dataset lists, foreign zips
def test_thread_counts_verbosity_and_checkpoint_periods_out_of_range_are_refused_up_front(
    tmp_path: Path, trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_helios.common.validate import check_num_threads

    logs, out = tmp_path / "logs", tmp_path / "bench"
    for bad in ("0", "-5"):
        one_line_error(train_args("sac", logs, None, 60, "--num-threads", bad), capsys,
                       f"--num-threads must be a whole number of threads >= 1 (-1 keeps torch's default); got {bad}")  # fmt: skip
    one_line_error(train_args("sac", logs, None, 60, "--verbose", "5"), capsys, "--verbose must be 0 (quiet), 1 (info) or 2")
    one_line_error(["evaluate", str(trained), "--episodes", "1", "--num-threads", "0"], capsys, "--num-threads must be")
    bench = ["bench", "--out", str(out), "--methods", "sac", "-n", "100"]
    one_line_error(bench + ["--num-threads", "0"], capsys, "--num-threads must be a whole number of threads >= 1")
    one_line_error(bench + ["--verbose", "5"], capsys, "--verbose must be 0 (quiet), 1 (info) or 2 (debug); got 5")
    one_line_error(bench + ["--checkpoint-freq", "-5"], capsys, "--checkpoint-freq must be a whole number of env steps >= 1")
    one_line_error(["pretrain", "--out", str(tmp_path / "p"), "--threads", "0", "--dataset", "x"], capsys,
                   "--threads must be a whole number of threads >= 1 (leave it out for torch's default)")  # fmt: skip
    assert not list(tmp_path.iterdir())  # no log folder, bench folder or run directory
    assert check_num_threads(-1) == -1 and check_num_threads(None, "--threads", torch_default=None) is None


def test_a_dataset_list_with_a_missing_member_is_refused_before_any_folder_or_collection(
    tmp_path: Path, kitchen_dataset, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sb3_helios.domains as domains

    def no_default(*args, **kwargs):
        raise AssertionError("the default dataset was collected before the missing one was refused")

    monkeypatch.setattr(domains.DomainSpec, "collect", no_default)
    work = tmp_path / "work"
    work.mkdir()
    missing = str(tmp_path / "missing")
    both = [str(kitchen_dataset.path), missing]
    expected = f"--dataset {str(kitchen_dataset.path)!r} + {missing!r}: Minari dataset {missing!r} not found"
    one_line_error(train_args("bc", work / "logs", None, 60, "--dataset", *both), capsys, expected)
    one_line_error(["bench", "--out", str(work / "bench"), "--methods", "bc", "-n", "100", "--dataset", *both], capsys,
                   expected)  # fmt: skip
    one_line_error(["pretrain", "--out", str(work / "p"), "--dataset", domains.default_domain().dataset_id, missing], capsys,
                   f"Minari dataset {missing!r} not found")  # fmt: skip
    one_line_error(["pretrain", "--out", str(work / "flat"), "--config", "flat_prior", "--dataset", *both], capsys, expected)
    # --resume without a run is refused before the default dataset it would otherwise need is collected.
    one_line_error(["pretrain", "--out", str(work / "none"), "--resume"], capsys, "nothing to resume: ")
    assert not list(work.iterdir())


def _pendulum_sac_zip(folder: Path) -> Path:
    """A plain SB3 SAC zip of Pendulum-v1 (3-D observations, 1-D actions), trained for a few steps."""
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=16, buffer_size=100,
                policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
    model.learn(20)
    model.save(folder / "pendulum_sac.zip")
    return folder / "pendulum_sac.zip"


def test_evaluate_refuses_a_zip_of_another_env_naming_both_shapes(tmp_path: Path, trained: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.training.zips import check_zip_spaces

    pendulum = _pendulum_sac_zip(tmp_path)
    one_line_error(["evaluate", str(pendulum), "--episodes", "1"], capsys,
                   f"observations of shape (3,) and actions of shape (1,), but {ENV} has (59,) and (9,) (a zip of another "
                   f"env); pass a zip trained on {ENV} by `helios-sb3 train`")  # fmt: skip
    assert [p.name for p in tmp_path.iterdir()] == ["pendulum_sac.zip"]  # no chart, no report
    # A skill model acts in its latent space: its observations are compared, not its actions.
    check_zip_spaces(trained, (59,), (9,), ENV)
    with pytest.raises(HeliosError, match=rf"observations of shape \(59,\), but {ENV} has \(60,\) "):
        check_zip_spaces(trained, (60,), (9,), ENV)


def test_an_interrupted_pretrain_says_how_to_continue(
    tmp_path: Path, synthetic_dataset, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sb3_helios.skills.pretrain as pretrain_module
    from sb3_helios.common.io import Terminated

    write_metrics = pretrain_module._write_metrics
    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)

    def stop_at(epoch: int, signal: type[BaseException]):
        def _write(rows, path):
            if len(rows) == epoch:  # before the epoch's checkpoint
                raise signal
            write_metrics(rows, path)

        return _write

    def pretrain_until(out: Path, epoch: int, signal: type[BaseException]) -> list[str]:
        monkeypatch.setattr(pretrain_module, "_write_metrics", stop_at(epoch, signal))
        capsys.readouterr()
        assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(out), "--config", str(config),
                     "--epochs", "2", "--no-progress"]) == (143 if signal is Terminated else 130)  # fmt: skip
        return capsys.readouterr().err.strip().splitlines()

    out = tmp_path / "p"
    err = pretrain_until(out, 2, Terminated)  # `kill`, in epoch 2
    assert err[-1] == "terminated" and f"continue with `helios-sb3 pretrain --out {out} --resume`" in err[-2], err
    monkeypatch.setattr(pretrain_module, "_write_metrics", write_metrics)
    assert main(["pretrain", "--out", str(out), "--resume", "--no-progress"]) == 0  # what it says: epoch 2 done
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 2
    err = pretrain_until(tmp_path / "q", 1, KeyboardInterrupt)  # Ctrl-C in epoch 1: no checkpoint yet
    assert err[-1] == "interrupted" and "nothing to resume; run the same call again to start over" in err[-2], err
    assert not (tmp_path / "q").exists()  # the folder it made, with nothing saved in it, is gone


def test_pretrain_refuses_a_full_disk_up_front_and_one_filling_up_leaves_no_half_made_run(
    tmp_path: Path, synthetic_dataset, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import errno
    import shutil
    from collections import namedtuple

    import sb3_helios.common.validate as validate
    import sb3_helios.skills.pretrain as pretrain_module

    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)
    command = ["pretrain", "--dataset", str(synthetic_dataset.path), "--config", str(config), "--no-progress"]
    usage = namedtuple("usage", "total used free")
    real_usage = shutil.disk_usage
    monkeypatch.setattr(validate.shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 500_000, 500_000))
    one_line_error([*command, "--out", str(tmp_path / "full")], capsys,
                   f"--out {str(tmp_path / 'full')!r} has 0.5 MB free, and a pretraining run needs ~")  # fmt: skip
    assert not (tmp_path / "full").exists()
    monkeypatch.setattr(validate.shutil, "disk_usage", real_usage)

    def disk_full(obj, path):  # the disk fills up as the first checkpoint is written
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(pretrain_module, "atomic_torch_save", disk_full)
    one_line_error([*command, "--out", str(tmp_path / "filling")], capsys,
                   f"cannot write {str(tmp_path / 'filling' / 'checkpoint.pt')!r}: No space left on device")  # fmt: skip
    assert not (tmp_path / "filling").exists()  # no config.yml or metrics.csv of a run that saved nothing
    # A path through `..` is the folder it names: a failed run leaves the user's files there.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("the user's")
    one_line_error([*command, "--out", str(tmp_path / "new" / ".." / "mine")], capsys, "No space left on device")
    assert (mine / "keep.txt").read_text() == "the user's"


def test_pretrain_counts_the_optimizer_state_of_a_checkpoint_before_it_has_any(tmp_path: Path, synthetic_dataset) -> None:
    """The free-space check's estimate of a checkpoint, made before the first step, is not short of the real one."""
    import sb3_helios.skills.pretrain as pretrain_module

    estimates = []
    real_estimate = pretrain_module._checkpoint_bytes
    config = tmp_path / "wide.yml"
    config.write_text(TINY_PRETRAIN.replace("hidden_size: 16", "hidden_size: 128"))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pretrain_module, "_checkpoint_bytes", lambda *a: estimates.append(real_estimate(*a)) or estimates[-1])
        assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--config", str(config), "--out",
                     str(tmp_path / "p"), "--no-progress"]) == 0  # fmt: skip
    size = (tmp_path / "p" / "checkpoint.pt").stat().st_size
    assert len(estimates) == 1 and 0.9 * size <= estimates[0] <= 1.5 * size, (estimates, size)


def test_pretrain_resume_of_a_finished_run_is_refused_and_leaves_its_files(
    tmp_path: Path, synthetic_dataset, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)
    out = tmp_path / "p"
    assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(out), "--config", str(config),
                 "--no-progress"]) == 0  # fmt: skip
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(out.rglob("*")) if p.is_file()}
    for extra in ([], ["--epochs", "1"]):
        one_line_error(["pretrain", "--out", str(out), "--resume", "--no-progress", *extra], capsys,
                       f"the run in {str(out)!r} already finished its 1 epochs (skill_model.pt is written); "
                       "pass --epochs larger than 1 to continue it")  # fmt: skip
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(out.rglob("*")) if p.is_file()} == before


# --------------------------------------------------------------------------- found by hostile probes
def test_env_kwargs_the_env_rejects_only_when_it_runs_are_one_line_before_any_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A maze map without a goal cell (the env asserts in reset) and a kwarg of the wrong type (Pendulum divides by it
    in step): refused by the domain's reset-and-step check, for train and bench, with nothing on disk."""
    logs = tmp_path / "logs"
    maze = ["train", "--algo", "sac", "--env", "PointMaze_UMaze-v3", "-n", "100", "-f", str(logs), "--verbose", "0"]
    # (a note first: sac's zoo config has no entry for these envs)
    one_line_error([*maze, "--env-kwargs", "maze_map:[[1]]"], capsys,
                   "PointMaze_UMaze-v3 fails with maze_map: [[1]] (AssertionError at 'assert ", notes=1)  # fmt: skip
    one_line_error(["train", "--algo", "sac", "--env", "Pendulum-v1", "-n", "50", "-f", str(logs), "--verbose", "0",
                    "--env-kwargs", "g:abc"], capsys, "Pendulum-v1 fails with g: 'abc' (TypeError: ", notes=1)  # fmt: skip
    one_line_error(["bench", "--env", "PointMaze_UMaze-v3", "--methods", "sac", "--seeds", "0", "-n", "100", "--out",
                    str(tmp_path / "bench"), "--env-kwargs", "maze_map:[[1]]"], capsys, "fails with", notes=1)  # fmt: skip
    assert not logs.exists() and not (tmp_path / "bench").exists()


def test_bench_refuses_up_front_what_its_workers_would_fail_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench"
    base = ["bench", "--methods", "sac", "-n", "100", "--out", str(out), "--verbose", "0"]
    one_line_error([*base, "--seeds", "99999999999"], capsys, "--seeds must be between 0 and 2**32 - 1")
    one_line_error([*base, "--seeds", "0", "--env", "CartPole-v1"], capsys, "actions must be a continuous Box vector")
    one_line_error(["bench", "--methods", "spirl", "-n", "100", "--out", str(out), "--pretrain-params", "optim.lr:-1"],
                   capsys, "the spirl prior's pretrain config (--pretrain-params or spirl): optim.lr must be > 0")  # fmt: skip
    assert not out.exists()
    # --report-only of a folder no bench wrote: refused, nothing written (it once wrote an empty kitchen report).
    one_line_error(["bench", "--report-only", "--out", str(out)], capsys, "holds no benchmark")
    (tmp_path / "empty").mkdir()
    one_line_error(["bench", "--report-only", "--out", str(tmp_path / "empty")], capsys, "holds no benchmark")
    assert not out.exists() and not any((tmp_path / "empty").iterdir())


def test_contradictory_data_and_env_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], kitchen_dataset,
                                                monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    # pretrain --env naming another env than the data's (the prior would be of the data's env, whatever --env said)
    one_line_error(["pretrain", "--env", "PointMaze_UMaze-v3", "--dataset", str(kitchen_dataset.path), "--config", "kitchen",
                    "--out", str(tmp_path / "p"), "--epochs", "1", "--no-progress"], capsys,
                   "--env PointMaze_UMaze-v3 but the dataset")  # fmt: skip
    # collect of one domain's data under another domain's play data id (a later pretrain would read it as that one's)
    one_line_error(["collect", "--env", "PointMaze_Large-v3", "--out", "helios/kitchen-scripted-v2", "--episodes", "1"],
                   capsys, "is a version of FrankaKitchen-v1's play data id")  # fmt: skip
    one_line_error(["pretrain", "--dataset", str(kitchen_dataset.path), "--config", str(tmp_path), "--out",
                    str(tmp_path / "p")], capsys, "is a directory; pass a YAML file")  # fmt: skip
    assert not (tmp_path / "p").exists() and not (tmp_path / "datasets").exists()


def test_bc_without_an_epoch_is_refused_as_a_hyperparameter_before_any_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kitchen_dataset
) -> None:
    logs = tmp_path / "logs"
    one_line_error(["train", "--algo", "bc", "--dataset", str(kitchen_dataset.path), "-n", "100", "-f", str(logs),
                    "-params", "bc_epochs:0"], capsys, "hyperparameter bc_epochs must be a whole number >= 1")  # fmt: skip
    assert not logs.exists()


def test_the_zoo_plugin_refuses_a_prior_of_another_domain_before_rl_zoo3_makes_folders(tmp_path: Path, prior: Path) -> None:
    import subprocess

    logs = tmp_path / "logs_zoo"
    env = {**os.environ, "HELIOS_PRIOR": str(prior)}  # a kitchen-sized prior on the maze's skill env
    done = subprocess.run([sys.executable, "-m", "sb3_helios.zoo", "train", "--algo", "helios", "--env",
                           "HeliosPointMazeSkill-v0", "-f", str(logs), "-n", "5"], env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and lines == [lines[-1]] and "obs_dim=59, action_dim=9 but the env has obs_dim=4" in lines[-1]
    assert not logs.exists()
