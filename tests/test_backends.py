"""The benchmark's backends: one tiny grid (sac and flat_prior x 2 seeds, real kitchen) on each gives the same results.

``local`` is the reference; ``ray`` runs on a local Ray instance, ``slurm`` through submitit's
local executor. flat_prior needs its prior pretrained first, so each backend also runs a job
that others wait for. The evaluation columns that depend on the computation only (everything
but ``wall_time_s``) must be equal, and so must the final policies' weights.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import pytest
import torch

from sb3_helios.benchmark import CSV_COLUMNS, read_rows, run_learning_benchmark
from sb3_helios.cli import main
from sb3_helios.train import zip_data

ENV = "FrankaKitchen-v1"
METHODS = ["sac", "flat_prior"]
SEEDS = [0, 1]
BUDGET, EVAL_FREQ = 200, 100
#: Every column of evaluations.csv but the wall time: what the same seeds must reproduce anywhere.
DETERMINISTIC = [c for c in CSV_COLUMNS if c != "wall_time_s"]
TINY = {"learning_starts": 20, "batch_size": 16, "buffer_size": 2000, "train_freq": 10,
        "policy_kwargs": "dict(net_arch=[32, 32])"}  # fmt: skip
PRETRAIN = {"optim": {"steps_per_epoch": 3, "batch_size": 16}, "plots": {"enabled": False}}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def grid(out: Path, dataset: Path, **changes: Any) -> dict[str, Any]:
    kwargs = dict(out_dir=out, methods=METHODS, seeds=SEEDS, n_timesteps=BUDGET, dataset=dataset, workers=2,
                  pretrain_epochs=1, pretrain_overrides=PRETRAIN, eval_freq=EVAL_FREQ, eval_episodes=1,
                  env_kwargs={"max_episode_steps": 30}, hyperparams={m: dict(TINY) for m in METHODS},
                  checkpoint_freq=EVAL_FREQ, verbose=0, final_episodes=2)  # fmt: skip
    kwargs.update(changes)
    return kwargs


def final_zip(out: Path, method: str, seed: int) -> Path:
    return out / "runs" / method / f"seed_{seed}" / method / f"{ENV}_1" / f"{ENV}.zip"


def deterministic_rows(out: Path) -> list[dict[str, Any]]:
    return [{k: r[k] for k in DETERMINISTIC} for r in read_rows(out / "evaluations.csv")]


def policy_weights(path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def local_grid(tmp_path_factory: pytest.TempPathFactory, kitchen_dataset) -> Path:
    """The grid on the default backend: two worker processes."""
    out = tmp_path_factory.mktemp("backend_local") / "bench"
    result = run_learning_benchmark(**grid(out, kitchen_dataset.path))
    assert [(o.method, o.seed, o.status) for o in result.runs] == [(m, s, "trained") for m in METHODS for s in SEEDS]
    return out


def assert_same_grid(out: Path, reference: Path) -> None:
    rows = deterministic_rows(out)
    assert rows == deterministic_rows(reference)
    assert sorted({(r["method"], r["seed"], r["env_steps"]) for r in rows}) == sorted(
        (m, s, k) for m in METHODS for s in SEEDS for k in (0, EVAL_FREQ, BUDGET)
    )
    assert all(r["wall_time_s"] >= 0 for r in read_rows(out / "evaluations.csv"))
    for method in METHODS:
        for seed in SEEDS:  # the same training, not only the same (often zero) subtask counts
            mine, theirs = policy_weights(final_zip(out, method, seed)), policy_weights(final_zip(reference, method, seed))
            assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine), (method, seed)
    assert (out / "priors" / "flat_prior" / "flat_prior.pt").is_file() and (out / "results.md").is_file()


def test_ray_backend_gives_the_local_backends_evaluations(local_grid: Path, tmp_path: Path, kitchen_dataset) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "bench"
    result = run_learning_benchmark(**grid(out, kitchen_dataset.path, backend="ray", backend_options={"num_cpus": 1}))
    assert [(o.method, o.seed, o.status) for o in result.runs] == [(m, s, "trained") for m in METHODS for s in SEEDS]
    assert_same_grid(out, local_grid)
    assert "Started a local Ray instance" not in (out / "logs" / "sac_seed0.log").read_text()  # the run's own output only


def test_slurm_backend_through_submitits_local_executor(local_grid: Path, tmp_path: Path, kitchen_dataset) -> None:
    pytest.importorskip("submitit")
    out = tmp_path / "bench"
    result = run_learning_benchmark(**grid(out, kitchen_dataset.path, backend="slurm",
                                           backend_options={"cluster": "local", "time": 10, "poll_s": 0.5}))  # fmt: skip
    assert [(o.method, o.seed, o.status) for o in result.runs] == [(m, s, "trained") for m in METHODS for s in SEEDS]
    assert_same_grid(out, local_grid)
    assert len(list((out / "slurm").glob("*_result.pkl"))) == len(METHODS) * len(SEEDS) + 1  # one job per run and prior


@pytest.mark.timeout(1200)  # two grids' worth of runs: slow when other jobs share the cores
def test_a_ray_grid_stopped_midway_resumes_without_redoing_or_losing_anything(tmp_path: Path, kitchen_dataset) -> None:
    """SIGINT to the bench once one run has finished and others have evaluated: the running runs are saved
    (``ray.cancel``), the next call skips the finished run, resumes the saved ones and trains the rest."""
    pytest.importorskip("ray")
    out, budget, freq = tmp_path / "bench", 600, 100
    params = [f"{k}:{v}" for k, v in TINY.items()]
    command = [sys.executable, "-m", "sb3_helios.cli", "bench", "--backend", "ray", "--workers", "2", "--out", str(out),
               "--methods", *METHODS, "--seeds", *map(str, SEEDS), "-n", str(budget), "--dataset", str(kitchen_dataset.path),
               "--eval-freq", str(freq), "--eval-episodes", "1", "--checkpoint-freq", str(freq), "--env-kwargs",
               "max_episode_steps:30", "--pretrain-epochs", "1", "--pretrain-params", "optim.steps_per_epoch:3",
               "optim.batch_size:16", "plots.enabled:False", "--verbose", "0", "--final-episodes", "2",
               "-params", *params]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    runs = [(m, s) for m in METHODS for s in SEEDS]

    def points(method: str, seed: int) -> list[int]:
        return sorted({r["env_steps"] for r in read_rows(out / "runs" / method / f"seed_{seed}" / "evaluations.csv")})

    def finished() -> list[tuple[str, int]]:
        return [r for r in runs if points(*r) and points(*r)[-1] == budget and final_zip(out, *r).is_file()]

    try:
        deadline = time.monotonic() + 400
        # One run finished, another past its first evaluation point after the one before training and at most
        # two points in, so that it is still training when the signal lands (on loaded cores a run near its
        # budget could finish in between, leaving nothing to save).
        while not (finished() and any(0 < points(*r)[-1] <= 2 * freq for r in runs if points(*r) and r not in finished())):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-3000:]
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr[-3000:]
    # Read after the stop: a run may have finished between the last look and the signal.
    steps = {r: zip_data(final_zip(out, *r))["num_timesteps"] for r in runs if final_zip(out, *r).is_file()}
    done_before = [r for r, n in steps.items() if n == budget]
    saved = {r: n for r, n in steps.items() if n < budget}
    # Interrupted runs are saved with their steps, none behind its last evaluation point (the one waited for is
    # past its first; a run the signal caught as it started is saved at 0 steps, which is right too).
    assert done_before and saved, steps
    assert all(n >= (points(*r) or [0])[-1] for r, n in saved.items()), steps
    for method, seed in saved:
        run_dir = final_zip(out, method, seed).parent
        assert (run_dir / "replay_buffer.pkl").is_file()
        assert "Interrupted: saved" in (out / "logs" / f"{method}_seed{seed}.log").read_text()
    stamps = {r: final_zip(out, *r).stat().st_mtime_ns for r in done_before}
    rows_before = {r: read_rows(out / "runs" / r[0] / f"seed_{r[1]}" / "evaluations.csv") for r in runs}

    result = run_learning_benchmark(
        **grid(out, kitchen_dataset.path, n_timesteps=budget, eval_freq=freq, checkpoint_freq=freq, backend="ray")
    )  # the same settings as the command's
    statuses = {(o.method, o.seed): o.status for o in result.runs}
    assert statuses == {r: "done" if r in done_before else "resumed" if r in saved else "trained" for r in runs}
    for r in runs:
        assert points(*r) == list(range(0, budget + 1, freq))
        rows = read_rows(out / "runs" / r[0] / f"seed_{r[1]}" / "evaluations.csv")
        if r in done_before or r in saved:  # nothing written before the stop is recomputed or lost
            kept = [row for row in rows_before[r] if r in done_before or row["env_steps"] <= saved[r]]
            assert rows[: len(kept)] == kept and (kept or saved.get(r) == 0), r
        # SB3 collects train_freq steps per rollout: a run saved mid-rollout by the stop resumes off the
        # train_freq grid and ends up to train_freq - 1 steps past the budget (its budget point is still made).
        assert budget <= zip_data(final_zip(out, *r))["num_timesteps"] < budget + TINY["train_freq"]
    for r, stamp in stamps.items():
        assert final_zip(out, *r).stat().st_mtime_ns == stamp  # the finished run was not touched


def test_a_slurm_job_signalled_before_its_time_limit_saves_its_run_and_is_requeued(tmp_path: Path, kitchen_dataset) -> None:
    """USR2 (Slurm's timeout / preemption signal) mid-run: the job saves, submitit requeues it, the new job resumes."""
    pytest.importorskip("submitit")
    import threading

    out, budget, freq = tmp_path / "bench", 600, 200
    results: dict[str, Any] = {}
    kwargs = grid(out, kitchen_dataset.path, methods=["sac"], seeds=[0], n_timesteps=budget, eval_freq=freq,
                  checkpoint_freq=freq, backend="slurm",
                  backend_options={"cluster": "local", "time": 10, "poll_s": 0.5})  # fmt: skip
    driver = threading.Thread(target=lambda: results.update(result=run_learning_benchmark(**kwargs)), daemon=True)
    driver.start()
    curve = out / "runs" / "sac" / "seed_0" / "evaluations.csv"
    deadline = time.monotonic() + 240
    while not any(0 < r["env_steps"] < budget for r in read_rows(curve)):
        assert driver.is_alive() and time.monotonic() < deadline, results
        time.sleep(0.1)
    rows_before = read_rows(curve)
    tasks = [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and _is_job_of(p, out)]
    assert len(tasks) == 1, tasks
    os.kill(tasks[0], signal.SIGUSR2)
    driver.join(timeout=300)
    assert [(o.method, o.status) for o in results["result"].runs] == [("sac", "resumed")]
    log = (out / "logs" / "sac_seed0.log").read_text()
    assert "Interrupted: saved" in log and f"sac seed 0: resuming to {budget} env steps" in log
    assert any("Requeued job" in f.read_text() for f in (out / "slurm").glob("*_log.*"))  # submitit's own requeue
    rows = read_rows(curve)
    assert sorted({r["env_steps"] for r in rows}) == list(range(0, budget + 1, freq))
    assert rows[: len(rows_before)] == rows_before  # nothing written before the signal is lost or recomputed
    # A run saved mid-rollout resumes off SB3's train_freq grid and may end up to train_freq - 1 steps
    # past its budget (its budget point is still made; the same bound as the Ray stop test's).
    assert budget <= zip_data(final_zip(out, "sac", 0))["num_timesteps"] < budget + TINY["train_freq"]


def _is_job_of(proc: Path, out: Path) -> bool:
    """Whether ``proc`` is a submitit job process (not its controller) of the bench folder ``out``."""
    try:
        command = (proc / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"submitit.core._submit" in command and any(str(out.resolve()).encode() in part for part in command)


@pytest.mark.parametrize(("options", "expected"), [
    (["--backend", "dask"], "unknown --backend 'dask'; choose one of: local, ray, slurm"),
    (["--ray-address", "auto"], "--ray-address: an option of --backend ray, but this call runs --backend local"),
    (["--backend", "ray", "--slurm-time", "60"], "--slurm-time: an option of --backend slurm, but this call runs"),
    (["--backend", "ray", "--ray-num-cpus", "0"], "--ray-num-cpus must be > 0"),
    (["--backend", "slurm", "--slurm-cluster", "local", "--slurm-params", "qos_level:high"],
     "--slurm-params: unknown key(s) ['qos_level']; submitit's Slurm"),
    (["--backend", "slurm", "--slurm-cluster", "pbs"], "unknown --slurm-cluster 'pbs'; use slurm or local"),
    (["--backend", "slurm", "--slurm-cluster", "local", "--slurm-time", "0"], "--slurm-time must be a whole number >= 1"),
])  # fmt: skip
def test_bad_backend_input_is_one_line_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       options: list[str], expected: str) -> None:  # fmt: skip
    if "slurm" in options:
        pytest.importorskip("submitit")
    if "ray" in options:
        pytest.importorskip("ray")
    out = tmp_path / "bench"
    capsys.readouterr()
    assert main(["bench", "--out", str(out), "--methods", "sac", "-n", "100", *options]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0], err
    assert not out.exists()  # refused before any folder or bench.yml is made


@pytest.mark.parametrize(("backend", "package", "extra"), [("ray", "ray", "ray"), ("slurm", "submitit", "slurm")])
def test_a_backend_without_its_package_names_the_extra(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch, backend: str, package: str,
                                                       extra: str) -> None:  # fmt: skip
    monkeypatch.setitem(sys.modules, package, None)  # `import ray` / `import submitit` now fails as if not installed
    monkeypatch.delitem(sys.modules, f"sb3_helios.backends.{backend}", raising=False)
    capsys.readouterr()
    assert main(["bench", "--out", str(tmp_path / "bench"), "--methods", "sac", "-n", "100", "--backend", backend]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f'error: --backend {backend} needs {package}, which is not installed: pip install -e ".[{extra}]" '
                   f"(or pip install {package})"]  # fmt: skip


def test_a_ray_address_of_no_known_form_is_refused_at_once() -> None:
    from sb3_helios.backends.ray import check_address
    from sb3_helios.common.errors import HeliosError

    for good in (None, "auto", "local", "10.0.0.5:6379", "ray://head:10001", "[::1]:6379"):
        check_address(good)
    for bad in ("garbage:::1", "host", "host:port", "ray://:10001", "host:0", "host:70000"):
        with pytest.raises(HeliosError, match="is not auto, local, HOST:PORT or ray://HOST:PORT"):
            check_address(bad)


def test_an_unreachable_ray_cluster_is_refused_before_anything_is_written(tmp_path: Path, monkeypatch, capsys) -> None:
    ray = pytest.importorskip("ray")

    def unreachable(*args, **kwargs):
        raise ConnectionError("Could not find any running Ray instance at 10.0.0.5:6379")

    monkeypatch.setattr(ray, "init", unreachable)
    out = tmp_path / "bench"
    assert main(["bench", "--out", str(out), "--methods", "sac", "--seeds", "0", "-n", "100", "--backend", "ray",
                 "--ray-address", "10.0.0.5:6379"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ray-address 10.0.0.5:6379: Could not find any running Ray instance" in err[0]
    assert not out.exists()  # no bench.yml, no folder


def test_the_backends_import_nothing_of_the_benchmark() -> None:
    """The dependency points one way, benchmark -> backends: the backends know jobs by their protocol only."""
    import ast

    import sb3_helios.backends

    folder = Path(sb3_helios.backends.__file__).parent
    for path in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or "", *(f"{node.module}.{a.name}" for a in node.names)]
            assert not any(n == "sb3_helios.benchmark" or n.startswith("sb3_helios.benchmark.") for n in names), (path, names)
    # Nor through another module: every backend imported in a fresh interpreter loads no benchmark module.
    backends = [
        name for name, (_, _, package) in sb3_helios.backends.BACKENDS.items() if package is None or _importable(package)
    ]
    code = ("import importlib, sys; import sb3_helios.backends as b; "
            f"[importlib.import_module(b.BACKENDS[n][0]) for n in {backends!r}]; "
            "print(sorted(m for m in sys.modules if m.startswith('sb3_helios.benchmark')))")  # fmt: skip
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]", loaded


def _importable(package: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(package) is not None
