"""Fault injection: ``pretrain``, ``train`` and ``bench`` killed at random moments, then called again.

Each command runs once uninterrupted in a subprocess (the reference), then, for a few killer seeds
and the three signals a run meets (a terminal's Ctrl-C, SIGINT to the process group; ``kill``,
SIGTERM to the process; ``kill -9``, SIGKILL to the process), it is started in its own session and
killed after a delay drawn from the killer seed within the reference's working time (from the
moment its work loop began to its end). The kill may come at any moment of the call, its last
checkpoint, final save and exit included (on loaded cores the call runs slower or faster than the
reference). The same command is then called once again (``--resume`` for pretrain and train; the
bench resumes by itself): it finishes the run, or, where the kill came after the run's end, says
the run is finished. The result is compared with the reference:

* pretrain (resume documented as exact): the final ``metrics.csv`` (less its timings) and the
  model's weights and DPM equal the reference's; the epochs the checkpoint held at the kill are
  kept as they were (their timings too: not redone).
* train (resume continues the run's grid, not its random streams: the model is reseeded with the
  run's seed and the env reset, so the resumed run is not bit-equal to an uninterrupted one): the
  run reaches its budget on the reference's evaluation and checkpoint grid; it resumes from the
  newest snapshot written before the kill (with its replay buffer after SIGINT / SIGTERM); the
  checkpoints and evaluations up to that snapshot equal the reference's (the run is deterministic
  up to the kill, and nothing snapshotted is lost or redone).
* bench: the run reaches its budget on the reference's grid; the evaluation rows written before
  the kill are kept as they were and equal the reference's.

Real FrankaKitchen-v1 with 30-step episodes, tiny networks and budgets; one torch thread.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

ENV = "FrankaKitchen-v1"
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGKILL": signal.SIGKILL}
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]
CHILD_ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONWARNINGS="ignore")
TIMEOUT = 180  # seconds any one call may take on loaded cores before the test gives up


# --------------------------------------------------------------------------- the killer
def _group_alive(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid``."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            alive.append(int(entry.name))
    return alive


@dataclass
class Kill:
    """What one killed call did: the signal, its delay after the marker, the exit code, its output."""

    name: str
    seed: int
    delay: float
    rc: int | None
    finished_first: bool  # the call ended before the signal was sent
    output: str

    def __str__(self) -> str:
        tail = "\n".join(self.output.strip().splitlines()[-15:])
        return (f"[killer seed {self.seed}, {self.name} {self.delay:.2f} s after the work began, exit {self.rc}"
                f"{', finished before the kill' if self.finished_first else ''}]\n{tail}")  # fmt: skip


def run_call(command: list[str], log: Path) -> tuple[int, str]:
    """One call to the end (its own session); its exit code and output."""
    with open(log, "w") as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=CHILD_ENV, start_new_session=True)
        try:
            rc = proc.wait(timeout=TIMEOUT)
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
    return rc, log.read_text()


def timed_reference(command: list[str], marker: Path, log: Path) -> tuple[float, str]:
    """The uninterrupted call: the seconds from ``marker`` appearing (the work began) to its end, its output."""
    with open(log, "w") as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=CHILD_ENV, start_new_session=True)
        try:
            began = None
            deadline = time.monotonic() + TIMEOUT
            while proc.poll() is None:
                if began is None and marker.exists():
                    began = time.monotonic()
                assert time.monotonic() < deadline, f"the reference call timed out: {command}"
                time.sleep(0.02)
            end = time.monotonic()
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert proc.returncode == 0 and began is not None, text[-3000:]
    return end - began, text


def kill_at_random(command: list[str], marker: Path, window: float, seed: int, name: str, log: Path) -> Kill:
    """Start ``command``, wait for ``marker`` (its work began), then send ``name`` after a delay drawn from ``seed``.

    SIGINT goes to the process group, as a terminal's Ctrl-C; SIGTERM and SIGKILL to the process,
    as ``kill`` does. Returns once the whole group has ended (a bench's workers save after their parent).
    """
    signum = SIGNALS[name]
    delay = float(np.random.default_rng([seed, int(signum)]).uniform(0.0, window))
    with open(log, "w") as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=CHILD_ENV, start_new_session=True)
        try:
            deadline = time.monotonic() + TIMEOUT
            while not marker.exists() and proc.poll() is None:
                assert time.monotonic() < deadline, f"{command} never began its work"
                time.sleep(0.02)
            time.sleep(delay)
            finished_first = proc.poll() is not None
            if not finished_first:
                if signum == signal.SIGINT:
                    os.killpg(proc.pid, signum)
                else:
                    proc.send_signal(signum)
            rc = proc.wait(timeout=TIMEOUT)
            while _group_alive(proc.pid):  # a worker saving after its parent died
                assert time.monotonic() < deadline + TIMEOUT, f"the group of {proc.pid} is still alive"
                time.sleep(0.05)
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
    kill = Kill(name, seed, delay, rc, finished_first, log.read_text())
    expected = {"SIGINT": 130, "SIGTERM": 143, "SIGKILL": -signal.SIGKILL}[name]
    # A signal in the last moment (after the run was saved) may find a process already on its way out.
    assert finished_first or rc in (expected, 0) or (name != "SIGKILL" and rc == -signum), f"unexpected exit\n{kill}"
    return kill


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_helios.cli", *args]


def param_cases(seeds: tuple[int, ...], names: tuple[str, ...] = tuple(SIGNALS)) -> list[Any]:
    return [pytest.param(seed, name, id=f"seed{seed}-{name}") for seed in seeds for name in names]


#: More killer seeds, each with every signal for every command: ``HELIOS_FAULT_SEEDS=0,1,2 pytest
#: tests/test_fault_injection.py`` (the repeated checks of bench/results/checks_*). Unset, the suite runs one
#: seed per signal for pretrain and train and one Ctrl-C for the bench (~6 min of the suite's time budget).
WIDE_SEEDS = tuple(int(seed) for seed in os.environ.get("HELIOS_FAULT_SEEDS", "").split(",") if seed.strip())


def fault_cases(default: list[Any]) -> list[Any]:
    """The killer cases of a test: ``default``, or every signal for each of :data:`WIDE_SEEDS` when set."""
    return param_cases(WIDE_SEEDS) if WIDE_SEEDS else default


@pytest.fixture(autouse=True)
def _needs_proc() -> None:
    if not Path("/proc").is_dir():
        pytest.skip("needs /proc (Linux) to follow a process group")


# --------------------------------------------------------------------------- pretrain
PRETRAIN_CONFIG = """\
net: {hidden_size: 16, latent_dim: 2, horizon: 5, decoder_layers: 1, prior_layers: 1}
optim: {batch_size: 16, steps_per_epoch: 60}
dpm: {min_birth_atoms: 40, refit_epochs: [0, 1, 2, 3, 5, 7]}
plots: {enabled: false}
"""
PRETRAIN_EPOCHS = 10


def pretrain_command(dataset: Path, config: Path, out: Path, *extra: str) -> list[str]:
    return cli("pretrain", "--dataset", str(dataset), "--out", str(out), "--config", str(config), "--epochs",
               str(PRETRAIN_EPOCHS), "--seed", "3", "--threads", "1", "--no-progress", *extra)  # fmt: skip


def metrics_rows(out: Path, timings: bool = False) -> list[dict[str, str]]:
    with open(out / "metrics.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return rows if timings else [{k: v for k, v in r.items() if not k.endswith("time_s")} for r in rows]


@pytest.fixture(scope="module")
def pretrain_reference(tmp_path_factory: pytest.TempPathFactory, synthetic_dataset) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("fi_pretrain")
    config = root / "tiny.yml"
    config.write_text(PRETRAIN_CONFIG)
    out = root / "reference"
    # config.yml is written just before the epoch loop starts.
    window, _ = timed_reference(pretrain_command(synthetic_dataset.path, config, out), out / "config.yml", root / "ref.log")
    return {"out": out, "config": config, "window": window, "dataset": synthetic_dataset.path}


@pytest.mark.parametrize(("seed", "name"), fault_cases(param_cases((0,))))
def test_pretrain_killed_at_random_resumes_to_the_uninterrupted_result(pretrain_reference: dict[str, Any], tmp_path: Path,
                                                                     seed: int, name: str) -> None:  # fmt: skip
    from sb3_helios.skills.skill_model import SkillModel

    ref = pretrain_reference
    out = tmp_path / "run"
    command = pretrain_command(ref["dataset"], ref["config"], out)
    kill = kill_at_random(command, out / "config.yml", ref["window"], seed, name, tmp_path / "killed.log")
    checkpoint = out / "checkpoint.pt"
    kept: list[dict[str, Any]] = []
    if checkpoint.is_file():  # what was snapshotted: these epochs must come back unchanged, timings and all
        kept = torch.load(checkpoint, map_location="cpu", weights_only=False)["metrics"]
    finished = (out / "skill_model.pt").is_file()  # written last: the kill came as the finished process exited
    calls = []
    if not kill.finished_first or kill.rc != 0:
        # One call finishes the run wherever the kill stopped it, or says it had finished.
        again = command + (["--resume"] if checkpoint.is_file() else ["--force"] if out.exists() else [])
        rc, text = run_call(again, tmp_path / "again0.log")
        calls.append((again[-1], rc))
        done = rc == 0 or (finished and rc == 2 and "already finished its" in text)
        assert done, f"{kill}\nthe next call {calls} did not finish:\n{text[-3000:]}"
    context = f"{kill}\nnext calls: {calls}; epochs snapshotted at the kill: {len(kept)}"
    # Exact resume: the metrics (less timings), the weights and the DPM equal the uninterrupted run's.
    assert metrics_rows(out) == metrics_rows(ref["out"]), context
    final, straight = SkillModel.load(out / "skill_model.pt"), SkillModel.load(ref["out"] / "skill_model.pt")
    want, got = straight.state_dict(), final.state_dict()
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want), context
    assert final.dpm is not None and straight.dpm is not None, context
    np.testing.assert_array_equal(final.dpm.means_, straight.dpm.means_, err_msg=context)
    # Nothing snapshotted was lost or redone: the checkpoint's epochs are the final file's first rows,
    # timings included (an epoch trained again would have other timings).
    rows = metrics_rows(out, timings=True)
    for i, row in enumerate(kept):
        assert all(same_value(row[k], rows[i][k]) for k in row if k in rows[i]), (
            f"epoch {i} of the checkpoint was redone\n{context}"
        )


def same_value(a: Any, b: str) -> bool:
    a, b = float(a), float(b)
    return a == b or (np.isnan(a) and np.isnan(b))


# --------------------------------------------------------------------------- train
TRAIN_ENV_STEPS = 300  # 100 skills of L = 3; evaluated every 20 skills, a checkpoint every 10
TRAIN_GRID = ["--eval-freq", "60", "--eval-episodes", "1", "--save-freq", "30"]
RUN_RE = re.compile(rf"{ENV}_(\d+)$")


@pytest.fixture(scope="module")
def train_prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("fi_prior") / "sm.pt"
    SkillModel(59, 9, SkillNetConfig(hidden_size=16, latent_dim=4, horizon=3, decoder_layers=1, prior_layers=1)).save(path)
    return path


def train_command(prior: Path, logs: Path) -> list[str]:
    return cli("train", "--algo", "helios", "--prior", str(prior), "-n", str(TRAIN_ENV_STEPS), "-f", str(logs), "--seed",
               "0", "--verbose", "1", *TRAIN_GRID, "--env-kwargs", "max_episode_steps:30", "-params", *TINY)  # fmt: skip


def latest_run(logs: Path) -> Path | None:
    runs = [(int(m.group(1)), p) for p in (logs / "helios").glob(f"{ENV}_*") if (m := RUN_RE.search(p.name))]
    return max(runs)[1] if runs else None


def checkpoints(run: Path) -> dict[int, Path]:
    found = {}
    for path in run.glob("rl_model_*_steps.zip"):
        found[int(path.name.split("_")[2])] = path
    return found


def snapshot_steps(run: Path | None) -> int:
    """The agent steps of the newest snapshot in ``run`` (0: none)."""
    from sb3_helios.train import zip_data

    if run is None:
        return 0
    steps = list(checkpoints(run))
    if (run / f"{ENV}.zip").is_file():
        steps.append(int(zip_data(run / f"{ENV}.zip")["num_timesteps"]))
    return max(steps, default=0)


def final_steps(run: Path | None) -> int | None:
    """The agent steps of the intact final zip in ``run`` (None: none)."""
    from sb3_helios.train import zip_data, zip_problem

    final = None if run is None else run / f"{ENV}.zip"
    return None if final is None or not final.is_file() or zip_problem(final) else int(zip_data(final)["num_timesteps"])


def policy_weights(path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = policy_weights(a), policy_weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def evaluations(run: Path) -> dict[str, np.ndarray]:
    with np.load(run / "evaluations.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def train_reference(tmp_path_factory: pytest.TempPathFactory, train_prior: Path) -> dict[str, Any]:
    logs = tmp_path_factory.mktemp("fi_train") / "logs"
    run = logs / "helios" / f"{ENV}_1"
    # progress.csv is opened with the logger, just before learn().
    window, _ = timed_reference(train_command(train_prior, logs), run / "progress.csv", logs.parent / "ref.log")
    return {"run": run, "window": window, "prior": train_prior}


@pytest.mark.parametrize(("seed", "name"), fault_cases(param_cases((0,))))
def test_train_killed_at_random_resumes_on_its_grid_and_loses_no_snapshot(train_reference: dict[str, Any], tmp_path: Path,
                                                                         seed: int, name: str) -> None:  # fmt: skip
    from sb3_helios.train import zip_data

    ref = train_reference
    logs = tmp_path / "logs"
    command = train_command(ref["prior"], logs)
    kill = kill_at_random(command, logs / "helios" / f"{ENV}_1" / "progress.csv", ref["window"], seed, name,
                          tmp_path / "killed.log")  # fmt: skip
    saved_on_signal = "Interrupted: saved" in kill.output
    at_kill = snapshot_steps(latest_run(logs))
    final_at_kill = final_steps(latest_run(logs))
    evals_at_kill = evaluations(latest_run(logs)) if at_kill and (latest_run(logs) / "evaluations.npz").is_file() else None
    calls: list[tuple[str, int]] = []
    starts: list[int] = []
    if not (kill.finished_first and kill.rc == 0):
        # One call finishes the run wherever the kill stopped it (after its last checkpoint too: the final
        # save is a point of its grid), or says it had finished: its final save at the budget came first.
        resumable = at_kill > 0
        again = cli("train", "--algo", "helios", "-f", str(logs), "--resume", "--verbose", "1") if resumable else command
        rc, text = run_call(again, tmp_path / "again0.log")
        calls.append(("--resume" if resumable else "new run", rc))
        match = re.search(r"Training helios on \S+ for (\d+) skills", text)
        if resumable and match:
            starts.append(TRAIN_ENV_STEPS // 3 - int(match.group(1)))
        finished = final_at_kill == TRAIN_ENV_STEPS // 3 and rc == 2 and "is already at 100 of 100 agent steps" in text
        assert rc == 0 or finished, f"{kill}\nthe next call {calls} did not finish:\n{text[-3000:]}"
    context = (f"{kill}\nsnapshot at the kill: {at_kill} skills (final zip: {final_at_kill}); next calls: {calls}; "
               f"resumed from {starts}")  # fmt: skip
    complete = at_kill == TRAIN_ENV_STEPS // 3
    if name != "SIGKILL" and not kill.finished_first and kill.rc != 0 and at_kill and not complete:
        # SIGINT / SIGTERM save the run where it stopped, with its replay buffer (README).
        assert saved_on_signal, context
    if calls and calls[0][0] == "--resume" and not complete:
        assert starts and starts[0] == at_kill, context  # the newest snapshot, none lost
        if saved_on_signal:
            assert "Loaded replay buffer" in (tmp_path / "again0.log").read_text(), context
    run = latest_run(logs)
    assert run is not None, context
    # The budget, on the reference's evaluation and checkpoint grid.
    assert zip_data(run / f"{ENV}.zip")["num_timesteps"] == TRAIN_ENV_STEPS // 3, context
    final_evals, ref_evals = evaluations(run), evaluations(ref["run"])
    assert list(final_evals["timesteps"]) == list(ref_evals["timesteps"]), context
    assert sorted(checkpoints(run)) == sorted(checkpoints(ref["run"])), context
    # Deterministic up to the kill: what was snapshotted equals the uninterrupted run's, and is kept.
    resumed_from = starts[0] if starts else at_kill  # no resume: the run was complete, or began anew
    for steps, path in checkpoints(run).items():
        if steps <= resumed_from:
            assert same_weights(path, checkpoints(ref["run"])[steps]), f"checkpoint {steps} differs\n{context}"
    upto = final_evals["timesteps"] <= resumed_from
    for key in ref_evals:
        np.testing.assert_array_equal(final_evals[key][upto], ref_evals[key][upto], err_msg=f"{key}\n{context}")
        if evals_at_kill is not None:  # the points written before the kill are kept (one cut short is redone)
            kept = evals_at_kill[key][evals_at_kill["timesteps"] <= resumed_from]
            np.testing.assert_array_equal(final_evals[key][: len(kept)], kept, err_msg=f"{key}\n{context}")


# --------------------------------------------------------------------------- bench
BENCH_BUDGET = 400


def bench_command(out: Path) -> list[str]:
    return cli("bench", "--out", str(out), "--methods", "sac", "--seeds", "0", "-n", str(BENCH_BUDGET), "--workers", "1",
               "--eval-freq", "200", "--eval-episodes", "1", "--checkpoint-freq", "100", "--env-kwargs",
               "max_episode_steps:30", "--verbose", "0", "-params", "learning_starts:20", "batch_size:16",
               "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])")  # fmt: skip


def bench_run(out: Path) -> Path:
    return out / "runs" / "sac" / "seed_0" / "sac" / f"{ENV}_1"


def bench_rows(out: Path, wall: bool = True) -> list[dict[str, Any]]:
    from sb3_helios.benchmark import read_rows

    rows = read_rows(out / "runs" / "sac" / "seed_0" / "evaluations.csv")
    return rows if wall else [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


@pytest.fixture(scope="module")
def bench_reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("fi_bench") / "bench"
    window, _ = timed_reference(bench_command(out), bench_run(out) / "progress.csv", out.parent / "ref.log")
    return {"out": out, "window": window}


@pytest.mark.parametrize(("seed", "name"), fault_cases(param_cases((0,), ("SIGINT",))))
def test_bench_killed_at_random_resumes_by_itself_and_keeps_its_points(bench_reference: dict[str, Any], tmp_path: Path,
                                                                      seed: int, name: str) -> None:  # fmt: skip
    from sb3_helios.benchmark import read_rows
    from sb3_helios.train import zip_data

    ref = bench_reference
    out = tmp_path / "bench"
    command = bench_command(out)
    kill = kill_at_random(command, bench_run(out) / "progress.csv", ref["window"], seed, name, tmp_path / "killed.log")
    final_zip = bench_run(out) / f"{ENV}.zip"
    at_kill = snapshot_steps(bench_run(out) if bench_run(out).is_dir() else None)
    final_steps_at_kill = final_steps(bench_run(out) if bench_run(out).is_dir() else None)
    worker_log = (out / "logs" / "sac_seed0.log").read_text() if (out / "logs" / "sac_seed0.log").is_file() else ""
    rows_at_kill = bench_rows(out)
    calls: list[int] = []
    if not (kill.finished_first and kill.rc == 0):  # one call finishes it, wherever the kill stopped it
        rc, text = run_call(command, tmp_path / "again0.log")
        calls.append(rc)
        assert rc == 0, f"{kill}\nthe next call {calls} did not finish:\n{text[-3000:]}"
    context = f"{kill}\nsaved at the kill: {at_kill} env steps, rows then: {len(rows_at_kill)}; next calls: {calls}"
    # The parent's signal reaches the worker (or its death does): the running run is saved (at 0 env steps
    # too, when the signal came in the evaluation before training).
    if "Interrupted: saved" in worker_log:
        assert final_steps_at_kill is not None, context
    assert int(zip_data(final_zip)["num_timesteps"]) == BENCH_BUDGET, context
    final, straight = bench_rows(out, wall=False), bench_rows(ref["out"], wall=False)
    grid = lambda rows: [(r["env_steps"], r["mode"]) for r in rows]  # noqa: E731
    assert grid(final) == grid(straight), context
    # Points up to the snapshot: deterministic (equal to the uninterrupted run's) and kept as written.
    upto = [i for i, r in enumerate(final) if r["env_steps"] <= at_kill]
    assert [final[i] for i in upto] == [straight[i] for i in upto], context
    kept = [r for r in rows_at_kill if r["env_steps"] <= at_kill]
    assert bench_rows(out)[: len(kept)] == kept, context
    # The report's evaluations.csv holds the finished run's rows.
    assert len(read_rows(out / "evaluations.csv")) == len(straight), context


# --------------------------------------------------------------------------- train: the moments the random kills found
@pytest.mark.parametrize("at", [20, 40])
def test_train_stopped_between_a_checkpoint_and_its_evaluation_keeps_its_grid(tmp_path: Path, train_prior: Path,
                                                                             monkeypatch: pytest.MonkeyPatch,
                                                                             capsys: pytest.CaptureFixture[str], at: int) -> None:  # fmt: skip
    """SIGTERM in the callbacks of a grid step, after its checkpoint and before its evaluation (at 40: the
    last step). The save of the interrupt ties with the checkpoint: the resume takes the one with the
    replay buffer; the cut-short evaluation is made on resuming (at the budget too) instead of lost."""
    from sb3_helios.cli import main
    from sb3_helios.common.io import Terminated
    from sb3_helios.train import SubtaskEvalCallback, parse_key_values, train

    original = SubtaskEvalCallback._on_step

    def killed_before_evaluating(self: Any) -> bool:
        if self.n_calls == at:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self)

    monkeypatch.setattr(SubtaskEvalCallback, "_on_step", killed_before_evaluating)
    torch.set_num_threads(1)
    # 120 env steps = 40 skills; evaluation and checkpoint every 30 env steps = 10 skills.
    with pytest.raises(Terminated):
        train("helios", prior=train_prior, n_timesteps=120, seed=0, hyperparams=parse_key_values(TINY), eval_freq=30,
              eval_episodes=1, save_freq=30, log_folder=tmp_path, env_kwargs={"max_episode_steps": 30}, verbose=0)  # fmt: skip
    monkeypatch.setattr(SubtaskEvalCallback, "_on_step", original)
    run = tmp_path / "helios" / f"{ENV}_1"
    assert sorted(checkpoints(run)) == list(range(10, at + 1, 10)) and snapshot_steps(run) == at
    assert list(evaluations(run)["timesteps"]) == list(range(10, at, 10))
    capsys.readouterr()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "1"]) == 0
    assert "Loaded replay buffer" in capsys.readouterr().out
    assert list(evaluations(run)["timesteps"]) == [10, 20, 30, 40]
    assert sorted(checkpoints(run)) == [10, 20, 30, 40]


#: ``train`` with its final save replaced by ``kill -9`` of itself: killed after its last checkpoint and evaluation.
KILLED_BEFORE_THE_FINAL_SAVE = """\
import os, signal, sys
from sb3_helios.training import experiment
experiment._save_final = lambda *args: os.kill(os.getpid(), signal.SIGKILL)
from sb3_helios.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_train_killed_between_its_last_checkpoint_and_its_final_save_finishes_on_resume(train_reference: dict[str, Any],
                                                                                       tmp_path: Path) -> None:  # fmt: skip
    """The moment a random SIGKILL found on a loaded machine: the run had its checkpoint at the budget, not its
    final zip. ``--resume`` makes that save from the checkpoint, training no more (the uninterrupted run's zip
    also has the gradient step SB3 takes after the last step's callbacks)."""
    ref, logs = train_reference, tmp_path / "logs"
    command = [sys.executable, "-c", KILLED_BEFORE_THE_FINAL_SAVE, *train_command(ref["prior"], logs)[3:]]
    rc, text = run_call(command, tmp_path / "killed.log")
    run = logs / "helios" / f"{ENV}_1"
    assert rc == -signal.SIGKILL and max(checkpoints(run)) == TRAIN_ENV_STEPS // 3, text[-3000:]
    assert not (run / f"{ENV}.zip").exists()
    resume = cli("train", "--algo", "helios", "-f", str(logs), "--resume", "--verbose", "1")
    rc, text = run_call(resume, tmp_path / "again.log")
    assert rc == 0 and "for 0 skills" in text, text[-3000:]
    last = TRAIN_ENV_STEPS // 3
    assert same_weights(run / f"{ENV}.zip", checkpoints(run)[last])
    assert same_weights(checkpoints(run)[last], checkpoints(ref["run"])[last])
    assert list(evaluations(run)["timesteps"]) == list(evaluations(ref["run"])["timesteps"])
    assert sorted(checkpoints(run)) == sorted(checkpoints(ref["run"]))
