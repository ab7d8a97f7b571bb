"""The learning benchmark: every method on the real FrankaKitchen-v1 with tiny priors and budgets, report, resumability."""

from __future__ import annotations

import contextlib
import csv
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml

from sb3_helios.benchmark import (
    CSV_COLUMNS,
    SETTINGS_NAME,
    WALL_TIME_ATTR,
    RunSpec,
    check_inputs,
    check_settings,
    curve_callback,
    default_methods,
    late_means,
    parse_method_params,
    parse_pretrain_params,
    prior_overrides,
    read_rows,
    read_settings,
    run_learning_benchmark,
    run_state,
    write_rows,
)
from sb3_helios.benchmark.evaluations import read_task_rates, task_rates
from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.machine import cpu_model
from sb3_helios.envs.kitchen import DEFAULT_TASKS
from sb3_helios.evaluate import load_for_evaluation
from sb3_helios.train import read_run_args, zip_data
from sb3_helios.training.evaluation import (
    EVAL_SEED,
    MODES,
    EpisodeResult,
    PolicyEvaluation,
    episode_arrays,
    stack_points,
    write_evaluations_npz,
)

ENV = "FrankaKitchen-v1"
MAZE = "PointMaze_Large-v3"
METHODS = tuple(default_methods())  # every registered method, in registration order
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BUDGET, EVAL_FREQ = 60, 30
# Tiny priors (1 epoch of 3 steps) and networks: the pipeline, not the learning, is under test.
PRETRAIN = {"net": {"hidden_size": 16, "prior_layers": 1, "decoder_layers": 1, "latent_dim": 4},
            "optim": {"steps_per_epoch": 3, "batch_size": 16}, "plots": {"enabled": False}}  # fmt: skip
TINY = {"learning_starts": 20, "batch_size": 16, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


#: Held-out episodes per mode of the final evaluation (the library's 50 would be most of the bench's time here).
FINAL_EPISODES = 2


def bench_kwargs(out: Path, dataset: Path, **changes: Any) -> dict[str, Any]:
    kwargs = dict(
        out_dir=out, methods=METHODS, seeds=[0], n_timesteps=BUDGET, dataset=dataset, workers=2, pretrain_epochs=1,
        pretrain_overrides=PRETRAIN, eval_freq=EVAL_FREQ, eval_episodes=1, env_kwargs={"max_episode_steps": 30},
        hyperparams={m: dict(TINY, **({"bc_epochs": 1} if m == "bc" else {})) for m in METHODS},
        checkpoint_freq=EVAL_FREQ, verbose=0, final_episodes=FINAL_EPISODES,
    )  # fmt: skip
    kwargs.update(changes)
    return kwargs


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory, kitchen_dataset) -> tuple[Path, Any, Path]:
    """One benchmark of all six methods, one seed each (two worker processes)."""
    out = tmp_path_factory.mktemp("bench") / "learning"
    result = run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path))
    return out, result, kitchen_dataset.path


def final_zip(out: Path, method: str, seed: int = 0) -> Path:
    return out / "runs" / method / f"seed_{seed}" / method / f"{ENV}_1" / f"{ENV}.zip"


def test_every_method_is_trained_evaluated_and_reported(bench: tuple[Path, Any, Path]) -> None:
    out, result, _ = bench
    assert [(o.method, o.status) for o in result.runs] == [(m, "trained") for m in METHODS], result.runs
    with open(out / "evaluations.csv", newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        raw = list(reader)
    rows = read_rows(out / "evaluations.csv")
    assert len(raw) == len(rows) == len(METHODS) * 3 * 2
    for method in METHODS:
        mine = [r for r in rows if r["method"] == method]
        # Before training and every EVAL_FREQ env steps; both policies at every point.
        assert sorted({(r["env_steps"], r["mode"]) for r in mine}) == [
            (s, m) for s in (0, 30, 60) for m in ("deterministic", "stochastic")
        ]
        assert all(r["seed"] == 0 and r["episodes"] == 1 and 0 <= r["mean_subtasks"] <= 4 for r in mine)
        assert all(0.0 <= r["success_rate"] <= 1.0 and r["std_subtasks"] == 0.0 for r in mine)  # one episode
        walls = [r["wall_time_s"] for r in mine if r["mode"] == "deterministic"]
        assert walls[0] == 0.0 and walls == sorted(walls) and walls[-1] > 0
        # The run reached its budget: 60 env steps (skills of L = 10 for the skill methods).
        assert zip_data(final_zip(out, method))["num_timesteps"] == (6 if method in ("helios", "spirl", "ssp") else 60)
        assert (out / "logs" / f"{method}_seed0.log").stat().st_size > 0
        # A finished run keeps no intermediate checkpoints or replay buffers.
        assert not list(final_zip(out, method).parent.glob("rl_model_*")) and not list(
            final_zip(out, method).parent.glob("*.pkl")
        )
    for name, artifact in (("helios", "skill_model.pt"), ("spirl", "skill_model.pt"), ("flat_prior", "flat_prior.pt")):
        assert (out / "priors" / name / artifact).is_file() and (out / "logs" / f"pretrain_{name}.log").is_file()
        assert (out / "phase1" / f"{name}_metrics.csv").is_file()
    for png in (out / "learning_curves.png", out / "phase1" / "phase1.png"):
        assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 5000
    md = (out / "results.md").read_text()
    for method in METHODS:
        assert f"| {method} | 1 | 60 |" in md
    assert "> 3.7" in md and "< 0.5" in md and "not comparable" in md  # the paper's figures, and the budget warning
    assert f"Made on {cpu_model()} ({torch.backends.cpu.get_cpu_capability()}):" in md  # the runs' machine.yml
    assert "| last 5 points, det. |" in md
    # helios against spirl at every budget, stochastic and deterministic (one seed each: no interval yet)
    gaps = md.split("## helios against spirl, budget by budget")[1].split("## Phase I")[0]
    assert gaps.count("| too few seeds |") == 2 * 3 and "| 30 | stochastic |" in gaps and "| 60 | deterministic |" in gaps
    assert "Kitchen settings: `max_episode_steps: 30` (not the paper's" in md
    assert "Hyperparameters changed from the zoo configs (`-params`): helios: `batch_size: 16`" in md
    assert "bc: `batch_size: 16`, `bc_epochs: 1`," in md  # each method's own overrides
    assert (
        "| helios | helios |" in md
        and "(cap 50) |" in md
        and "| spirl | spirl, ssp |" in md
        and "| flat_prior | flat_prior |" in md
    )
    settings = yaml.safe_load((out / "bench.yml").read_text())
    assert settings["eval_tasks"] == settings["tasks"] and settings["hyperparams"]["bc"]["bc_epochs"] == 1
    assert "final_episodes" not in settings  # it changes no run: a later call may ask for more


def test_every_final_model_is_evaluated_on_held_out_episodes(bench: tuple[Path, Any, Path]) -> None:
    from sb3_helios.benchmark.final import FINAL_CSV, FINAL_SEED, read_final_rows
    from sb3_helios.evaluate import evaluate_model

    out, _, _ = bench
    rows = read_final_rows(out / FINAL_CSV)
    assert sorted((r["method"], r["mode"]) for r in rows) == sorted((m, mode) for m in METHODS for mode in MODES)
    assert {(r["episodes"], r["first_seed"], r["seed"]) for r in rows} == {(FINAL_EPISODES, FINAL_SEED, 0)}
    assert FINAL_SEED >= EVAL_SEED + 10_000  # away from every curve episode (EVAL_SEED + i)
    # A row is the final zip's score on those episodes, as `evaluate --seed FINAL_SEED` gives it.
    sac = next(r for r in rows if r["method"] == "sac" and r["mode"] == "deterministic")
    report = evaluate_model(final_zip(out, "sac"), episodes=FINAL_EPISODES, seed=FINAL_SEED, plot=False,
                            env_kwargs={"max_episode_steps": 30})  # fmt: skip
    assert sac["mean_subtasks"] == pytest.approx(float(report.subtasks.mean()))
    md = (out / "results.md").read_text()
    table = md.split("## Final scores on held-out episodes (subtasks of 4)")[1].split("##")[0]
    assert f"| helios | stochastic | 1 | {FINAL_EPISODES} |" in table and "last 5 points" in table


def test_a_second_invocation_redoes_nothing(bench: tuple[Path, Any, Path]) -> None:
    out, _, dataset = bench
    stamps = {m: final_zip(out, m).stat().st_mtime_ns for m in METHODS}
    prior_stamp = (out / "priors" / "helios" / "skill_model.pt").stat().st_mtime_ns
    final_stamp = (out / "final_evaluations.csv").stat().st_mtime_ns
    before = read_rows(out / "evaluations.csv")
    result = run_learning_benchmark(**bench_kwargs(out, dataset))
    assert [o.status for o in result.runs] == ["done"] * len(METHODS)  # no run started, nothing pretrained (below)
    assert {m: final_zip(out, m).stat().st_mtime_ns for m in METHODS} == stamps
    assert (out / "priors" / "helios" / "skill_model.pt").stat().st_mtime_ns == prior_stamp
    assert read_rows(out / "evaluations.csv") == before
    assert (out / "final_evaluations.csv").stat().st_mtime_ns == final_stamp  # evaluated once


def test_a_larger_budget_resumes_the_run_and_keeps_its_curve(bench: tuple[Path, Any, Path]) -> None:
    out, _, dataset = bench
    before = [r for r in read_rows(out / "evaluations.csv") if r["method"] == "sac"]
    result = run_learning_benchmark(**bench_kwargs(out, dataset, methods=["sac"], n_timesteps=90, workers=1))
    assert [(o.method, o.status) for o in result.runs] == [("sac", "resumed")]
    assert zip_data(final_zip(out, "sac"))["num_timesteps"] == 90
    after = read_rows(out / "evaluations.csv")
    sac = [r for r in after if r["method"] == "sac"]
    assert sac[: len(before)] == before and sorted({r["env_steps"] for r in sac}) == [0, 30, 60, 90]
    assert {r["method"] for r in after} == set(METHODS)  # the report still covers every run in the folder
    args = yaml.safe_load((final_zip(out, "sac").parent / ENV / "args.yml").read_text())
    assert args["n_timesteps"] == 90
    # Its held-out final score is the continued zip's, not the one kept from the 60-step budget.
    from sb3_helios.benchmark.final import FINAL_CSV, read_final_rows

    finals = read_final_rows(out / FINAL_CSV)
    assert sorted(r["env_steps"] for r in finals if r["method"] == "sac") == [90, 90]
    assert len(finals) == 2 * len(METHODS)  # one row per run and mode: the old sac rows replaced


def test_every_run_writes_the_evaluations_npz_rl_zoo3_plots(bench: tuple[Path, Any, Path]) -> None:
    """Each run folder's ``evaluations.npz``: SB3's EvalCallback layout, rebuilt from the run's CSV rows (each point once)."""
    out, _, _ = bench
    episode_keys = ("results", "ep_lengths", "successes", "subtasks")
    for method in METHODS:
        rows = read_rows(out / "runs" / method / "seed_0" / "evaluations.csv")
        with np.load(final_zip(out, method).parent / "evaluations.npz") as npz:
            evals = dict(npz)
        per_episode = (*episode_keys, "tasks_done")
        assert set(evals) == {
            "timesteps",
            "env_steps",
            "task_names",
            *(k + s for k in per_episode for s in ("", "_stochastic")),
        }
        assert evals["task_names"].tolist() == list(DEFAULT_TASKS)  # the evaluation env's tasks, in order
        for suffix, mode in (("", "deterministic"), ("_stochastic", "stochastic")):
            mine = [r for r in rows if r["mode"] == mode]
            points = [r["env_steps"] for r in mine]
            # The grid once, in order (after the test above, the resumed sac run's 0 to 90: its earlier points kept).
            assert evals["timesteps"].tolist() == evals["env_steps"].tolist() == points == sorted(set(points))
            assert points[:3] == [0, 30, 60]
            for key in episode_keys:
                assert evals[key + suffix].shape == (len(points), 1), (method, key + suffix)  # (points, episodes)
            # A kitchen return counts the subtasks completed: results' means are the CSV's.
            means = [r["mean_subtasks"] for r in mine]
            assert evals["results" + suffix].mean(axis=1).tolist() == pytest.approx(means)
            assert evals["subtasks" + suffix].mean(axis=1).tolist() == pytest.approx(means)
            assert evals["successes" + suffix].mean(axis=1).tolist() == pytest.approx([r["success_rate"] for r in mine])
            assert ((evals["ep_lengths" + suffix] > 0) & (evals["ep_lengths" + suffix] <= 30)).all()
            # Which tasks each episode did: (points, episodes, tasks), 0/1, summing to its subtasks.
            done = evals["tasks_done" + suffix]
            assert done.shape == (len(points), 1, len(DEFAULT_TASKS)) and set(np.unique(done)) <= {0, 1}
            assert (done.sum(axis=2) == evals["subtasks" + suffix]).all()
    rates = list(csv.DictReader((out / "task_rates.csv").open()))
    assert {(r["method"], r["mode"], r["task"]) for r in rates} == {
        (m, mode, t) for m in METHODS for mode in ("deterministic", "stochastic") for t in DEFAULT_TASKS
    }
    assert "## Each task along the curve" in (out / "results.md").read_text()


def test_task_rates_read_each_tasks_completion_and_skip_unknown_points(tmp_path: Path) -> None:
    """Per-task rates from the npz arrays; a point recorded before the arrays existed (-1) is left out."""
    episodes = [EpisodeResult(2.0, 280, ["kettle", "microwave"], False), EpisodeResult(1.0, 280, ["kettle"], False),
                EpisodeResult(0.0, 280, [], False), EpisodeResult(3.0, 250, ["light switch", "kettle", "microwave"], False)]  # fmt: skip
    result = PolicyEvaluation(True, episodes)
    tasks = ["microwave", "kettle", "light switch"]
    done = result.tasks_done(tasks)
    assert done.tolist() == [[1, 1, 0], [0, 1, 0], [0, 0, 0], [1, 1, 1]]
    assert (done.sum(axis=1) == result.subtasks).all()
    now = episode_arrays(result, tasks)
    before = episode_arrays(result)  # a point of an older run: no per-task arrays
    arrays = {"timesteps": [0, 100], "task_names": np.array(tasks)}
    for suffix in ("", "_stochastic"):
        arrays.update(stack_points([before, now], suffix, len(tasks)))
    path = tmp_path / "evaluations.npz"
    write_evaluations_npz(path, arrays)
    rows = task_rates(path, "helios", 3)
    assert {(r["env_steps"], r["mode"]) for r in rows} == {(100, "deterministic"), (100, "stochastic")}
    by_task = {r["task"]: r["rate"] for r in rows if r["mode"] == "deterministic"}
    assert by_task == {"microwave": 0.5, "kettle": 0.75, "light switch": 0.25}
    assert all(r["seed"] == 3 and r["episodes"] == 4 for r in rows)


def test_run_state_tells_finished_interrupted_and_lost_runs_apart(bench: tuple[Path, Any, Path], tmp_path: Path) -> None:
    import shutil

    out, _, _ = bench
    folder = tmp_path / "seed_0"
    shutil.copytree(out / "runs" / "helios" / "seed_0", folder)
    run_dir = folder / "helios" / f"{ENV}_1"
    spec = RunSpec("helios", 0, BUDGET, str(folder), str(tmp_path / "log"), None, None, {}, {}, {}, EVAL_FREQ, 1,
                   EVAL_FREQ, True, False, False, "cpu", 1, 0)  # fmt: skip
    assert run_state(spec) == "done"
    spec.n_timesteps = 2 * BUDGET
    assert run_state(spec) == "resume"  # the final zip (as Ctrl-C saves it) is short of the budget
    (run_dir / f"{ENV}.zip").rename(run_dir / "rl_model_3_steps.zip")  # a crash after a checkpoint
    assert run_state(spec) == "resume"
    (run_dir / "rl_model_3_steps.zip").unlink()
    assert run_state(spec) == "new"  # nothing to resume from: started over


@pytest.mark.parametrize(
    ("keep_buffers", "keep_checkpoints", "kept"),
    [
        (False, False, {"FrankaKitchen-v1.zip"}),
        (True, False, {"FrankaKitchen-v1.zip", "replay_buffer.pkl"}),  # not the last checkpoint's copy of it
        (False, True, {"FrankaKitchen-v1.zip", "rl_model_10_steps.zip", "rl_model_20_steps.zip"}),
        (True, True, {"FrankaKitchen-v1.zip", "replay_buffer.pkl", "rl_model_10_steps.zip", "rl_model_20_steps.zip",
                      "rl_model_replay_buffer_20_steps.pkl"}),
    ],
)  # fmt: skip
def test_a_finished_run_keeps_one_replay_buffer_at_most_unless_its_checkpoints_are_kept(
    tmp_path: Path, keep_buffers: bool, keep_checkpoints: bool, kept: set[str]
) -> None:
    from sb3_helios.benchmark.jobs import _tidy_finished

    spec = RunSpec("sac", 0, BUDGET, str(tmp_path), str(tmp_path / "log"), None, None, {}, {}, {}, EVAL_FREQ, 1,
                   EVAL_FREQ, True, keep_buffers, keep_checkpoints, "cpu", 1, 0)  # fmt: skip
    spec.run_dir.mkdir(parents=True)
    names = ["FrankaKitchen-v1.zip", "replay_buffer.pkl", "rl_model_10_steps.zip", "rl_model_20_steps.zip",
             "rl_model_replay_buffer_20_steps.pkl"]  # fmt: skip
    for name in names:
        (spec.run_dir / name).write_bytes(b"x")
    _tidy_finished(spec)
    assert {p.name for p in spec.run_dir.iterdir()} == kept


def test_settings_that_change_results_are_refused(bench: tuple[Path, Any, Path]) -> None:
    out, _, dataset = bench
    with pytest.raises(HeliosError, match="other settings.*eval_episodes: 1 -> 3"):
        run_learning_benchmark(**bench_kwargs(out, dataset, eval_episodes=3))
    with pytest.raises(HeliosError, match="other settings.*overlap: None -> True"):
        run_learning_benchmark(**bench_kwargs(out, dataset, overlap=True))  # an exact-mode folder stays exact
    with pytest.raises(HeliosError, match="unknown method"):
        run_learning_benchmark(**bench_kwargs(out, dataset, methods=["ppo"]))
    with pytest.raises(HeliosError, match="does not exist"):
        run_learning_benchmark(**bench_kwargs(out, dataset, priors={"helios": out / "missing.pt"}))


def test_a_bench_moved_beside_its_prior_resumes_from_its_relative_records_and_from_old_absolute_ones(
    tmp_path: Path, tiny_skill_model
) -> None:
    """bench.yml and args.yml name the given prior relative to themselves: moved together, the folders still resume.

    Records written before (absolute paths) resume as they did, and are written relative from then on.
    """
    import shutil

    def spirl_bench(out: Path, prior: Path, n: int) -> dict[str, Any]:
        return bench_kwargs(out, None, methods=["spirl"], priors={"spirl": prior}, n_timesteps=n, workers=1,
                            final_episodes=0)  # fmt: skip

    first, moved = tmp_path / "first", tmp_path / "moved"
    prior = tiny_skill_model.save(first / "prior_spirl" / "skill_model.pt")
    run_learning_benchmark(**spirl_bench(first / "bench", prior, 30))
    relative_prior = "../" * 7 + "prior_spirl/skill_model.pt"  # from runs/spirl/seed_0/spirl/<env>_1/<env>/
    assert yaml.safe_load((first / "bench" / SETTINGS_NAME).read_text())["priors"] == {
        "spirl": "../prior_spirl/skill_model.pt"
    }
    args_path = final_zip(first / "bench", "spirl").parent / ENV / "args.yml"
    raw = yaml.safe_load(args_path.read_text())
    assert (raw["prior"], raw["log_folder"]) == (relative_prior, "../../..")
    assert read_run_args(args_path)["prior"] == str(prior.resolve())

    moved.mkdir()
    for name in ("bench", "prior_spirl"):  # side by side, as into bench/results/; the first place is gone
        shutil.move(first / name, moved / name)
    out, prior = moved / "bench", moved / "prior_spirl" / "skill_model.pt"
    args_path = final_zip(out, "spirl").parent / ENV / "args.yml"
    assert main(["bench", "--out", str(out), "--report-only", "--verbose", "0"]) == 0
    assert f"| spirl | spirl | given (`{prior.resolve()}`) |" in (out / "results.md").read_text()  # its prior found

    # Old records (absolute paths, as every record before) still resume, then are written relative.
    old = yaml.safe_load((out / SETTINGS_NAME).read_text())
    (out / SETTINGS_NAME).write_text(yaml.safe_dump({**old, "priors": {"spirl": str(prior.resolve())}}, sort_keys=False))
    args_path.write_text(yaml.safe_dump({**raw, "prior": str(prior.resolve()), "log_folder": str(args_path.parents[3])}))
    result = run_learning_benchmark(**spirl_bench(out, prior, 60))
    assert [(o.method, o.status) for o in result.runs] == [("spirl", "resumed")], result.runs
    assert yaml.safe_load((out / SETTINGS_NAME).read_text())["priors"] == {"spirl": "../prior_spirl/skill_model.pt"}
    assert yaml.safe_load(args_path.read_text())["prior"] == relative_prior
    # The relative records and the prior given as an absolute path: the same settings, nothing to redo.
    assert [o.status for o in run_learning_benchmark(**spirl_bench(out, prior, 60)).runs] == ["done"]
    # train --resume of the moved run: its args.yml's prior is the --prior given here.
    argv = ["train", "--algo", "spirl", "--resume", "-f", str(out / "runs" / "spirl" / "seed_0"), "-n", "90",
            "--prior", str(prior), "--verbose", "0"]  # fmt: skip
    assert main(argv) == 0
    assert zip_data(final_zip(out, "spirl"))["num_timesteps"] == 90 // 3 and read_run_args(args_path)["prior"] == str(
        prior.resolve()
    )


def test_an_overlapped_bench_trains_each_run_with_its_env_in_a_worker(tmp_path: Path, kitchen_dataset) -> None:
    """``overlap=True`` reaches every run's train() (its args.yml), is recorded in bench.yml and said in the report."""
    out = tmp_path / "bench"
    result = run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path, methods=["sac"], workers=1, overlap=True))
    assert [(o.method, o.status) for o in result.runs] == [("sac", "trained")], result.runs
    args = yaml.safe_load((final_zip(out, "sac").parent / ENV / "args.yml").read_text())
    assert args["overlap"] is True
    assert yaml.safe_load((out / "bench.yml").read_text())["overlap"] is True
    assert "overlapped with the updates" in (out / "results.md").read_text()
    assert sorted({r["env_steps"] for r in read_rows(out / "evaluations.csv")}) == list(range(0, BUDGET + 1, EVAL_FREQ))


def test_bc_clones_from_several_datasets(tmp_path: Path, kitchen_dataset, monkeypatch) -> None:
    """``dataset=[A, B]`` reaches bc's train() (its args.yml) and bench.yml as both records, and the report names both."""
    from sb3_helios.data.kitchen_collect import PlayConfig, collect_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    other = tmp_path / "light"
    collect_dataset(other, episodes=1, seed=0, progress=False, config=PlayConfig(tasks=("light switch",), episode_steps=60))
    out, both = tmp_path / "bench", [kitchen_dataset.path, other]
    result = run_learning_benchmark(**bench_kwargs(out, both, methods=["bc"], workers=1))
    assert [(o.method, o.status) for o in result.runs] == [("bc", "trained")], result.runs
    records = [str(p.resolve()) for p in both]
    assert read_settings(out)["dataset"] == records  # (recorded relative to bench.yml's folder)
    assert read_run_args(final_zip(out, "bc").parent / ENV / "args.yml")["dataset"] == records
    assert f"Dataset: `{records[0]}` + `{records[1]}`." in (out / "results.md").read_text()
    from sb3_helios.baselines.bc import BCSAC

    cloned = BCSAC.load(final_zip(out, "bc")).bc_info  # cloned from the episodes of both
    assert (cloned["n_episodes"], cloned["episodes_per_dataset"]) == (5, [4, 1])


def test_report_only_from_the_cli(bench: tuple[Path, Any, Path], capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = bench
    (out / "results.md").unlink()
    assert main(["bench", "--out", str(out), "--report-only", "--methods", "sac", "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert "results.md" in capsys.readouterr().out and "| helios | 1 |" in md
    # The folder's settings describe the runs, not this call's defaults (1.5M env steps, --methods sac).
    assert "Budget 90 env steps" in md and "| helios | helios |" in md


def test_the_report_keeps_unfinished_runs_out_of_the_table(bench: tuple[Path, Any, Path], tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(bench[0], out)
    final = final_zip(out, "helios")
    final.rename(final.with_name("rl_model_3_steps.zip"))  # helios interrupted after a checkpoint
    assert main(["bench", "--out", str(out), "--report-only", "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert "| helios | 0 | – |" in md and "| spirl | 1 |" in md
    assert "helios seed 0 (last point 60 env steps)" in md and "the same command resumes them" in md
    assert {r["method"] for r in read_rows(out / "evaluations.csv")} == set(METHODS)  # the CSV keeps every point


def test_report_only_keeps_the_points_of_runs_whose_folders_are_gone(bench: tuple[Path, Any, Path], tmp_path: Path) -> None:
    """A report copied without its run folders (as a committed in-progress bench is) loses no point when made again."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(bench[0], out)
    assert main(["bench", "--out", str(out), "--report-only", "--verbose", "0"]) == 0
    points, rates = read_rows(out / "evaluations.csv"), read_task_rates(out / "task_rates.csv")
    assert any(r["method"] == "helios" for r in rates)  # helios's per-task rows, to be kept
    shutil.rmtree(out / "runs" / "helios")
    assert main(["bench", "--out", str(out), "--report-only", "--verbose", "0"]) == 0
    assert read_rows(out / "evaluations.csv") == points  # helios's points kept, in the same order
    assert sorted(read_task_rates(out / "task_rates.csv"), key=str) == sorted(rates, key=str)
    md = (out / "results.md").read_text()
    assert "| helios | 0 | – |" in md and "| spirl | 1 |" in md  # out of the table: no run to tell it finished
    last = max(r["env_steps"] for r in points if r["method"] == "helios")
    assert f"earlier `evaluations.csv` (a run folder under `runs/` replaces them): helios seed 0 (to {last} env steps)" in md
    assert "## Each task along the curve" in md and f"| helios | {last} |" in md


def test_zero_shot_evaluation_on_other_tasks(tmp_path: Path, kitchen_dataset) -> None:
    out = tmp_path / "zero_shot"
    run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path, methods=["sac"], n_timesteps=30, workers=1,
                                          tasks=["microwave", "kettle"], eval_tasks=["slide cabinet"]))  # fmt: skip
    settings = yaml.safe_load((out / "bench.yml").read_text())
    assert settings["tasks"] == ["microwave", "kettle"] and settings["eval_tasks"] == ["slide cabinet"]
    md = (out / "results.md").read_text()
    assert "Tasks evaluated: slide cabinet (1 subtasks); trained on: microwave, kettle" in md
    # The paper's 4-task figures are not set beside another task list.
    assert "so the table has no paper column" in md and "> 3.7" not in md and "paper (1.5M" not in md
    lines = md.splitlines()
    start = lines.index(next(line for line in lines if line.startswith("| method | seeds |")))
    table = lines[start : start + 3]  # header, separator, the sac row
    assert table[2].startswith("| sac | 1 | 30 |") and len({line.count("|") for line in table}) == 1
    assert all(r["mean_subtasks"] <= 1 for r in read_rows(out / "evaluations.csv"))
    run_args = yaml.safe_load((final_zip(out, "sac").parent / ENV / "args.yml").read_text())
    assert run_args["env_kwargs"]["tasks"] == ["microwave", "kettle"]  # trained on --tasks


def test_a_skill_run_that_ends_between_grid_points_is_evaluated_at_its_end(tmp_path: Path, kitchen_dataset) -> None:
    # 25-step episodes cut every third skill to 5 steps: 6 skills cover 50 env steps of the budget of 60.
    out = tmp_path / "short_skills"
    run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path, methods=["ssp"], workers=1,
                                          env_kwargs={"max_episode_steps": 25}))  # fmt: skip
    model = zip_data(final_zip(out, "ssp"))
    assert model["num_timesteps"] == 6 and model["num_env_steps"] < BUDGET
    rows = read_rows(out / "evaluations.csv")
    assert sorted({r["env_steps"] for r in rows}) == [0, 30, BUDGET]  # the final policy, labelled with the budget
    assert rows[-1]["wall_time_s"] >= rows[-3]["wall_time_s"]
    # A run finished before this evaluation existed: the next invocation evaluates its final zip, once.
    write_rows([r for r in rows if r["env_steps"] < BUDGET], out / "runs" / "ssp" / "seed_0" / "evaluations.csv")
    stamp = final_zip(out, "ssp").stat().st_mtime_ns
    again = run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path, methods=["ssp"], workers=1,
                                                  env_kwargs={"max_episode_steps": 25}))  # fmt: skip
    assert [o.status for o in again.runs] == ["final point evaluated"]
    backfilled = read_rows(out / "evaluations.csv")
    assert [(r["env_steps"], r["mode"]) for r in backfilled] == [(r["env_steps"], r["mode"]) for r in rows]
    # Same policy, same episodes; the wall time is the one the zip saved at the end of training.
    assert backfilled[-2] == rows[-2] | {"wall_time_s": round(model[WALL_TIME_ATTR], 3)}
    assert rows[-4]["wall_time_s"] < model[WALL_TIME_ATTR] <= rows[-2]["wall_time_s"] + 1e-3  # rows are rounded to ms
    assert final_zip(out, "ssp").stat().st_mtime_ns == stamp  # evaluated, not retrained
    third = run_learning_benchmark(**bench_kwargs(out, kitchen_dataset.path, methods=["ssp"], workers=1,
                                                  env_kwargs={"max_episode_steps": 25}))  # fmt: skip
    assert [o.status for o in third.runs] == ["done"]


def test_the_final_point_is_the_final_zips_policy(tmp_path: Path) -> None:
    """The point at the budget is evaluated after the last gradient update, as the zip is saved."""
    from sb3_helios.benchmark import LearningCurveCallback
    from sb3_helios.train import train

    updates_at: dict[int, int] = {}  # evaluation point -> gradient updates the model had made

    class RecordingCurve(LearningCurveCallback):
        def _evaluate(self, point: int, wall: float | None = None) -> None:
            updates_at[point] = self.model._n_updates
            super()._evaluate(point, wall)

    callback = RecordingCurve("sac", 0, tmp_path / "curve.csv", "flat", {"max_episode_steps": 30, "tasks": ["microwave"]},
                              EVAL_FREQ, 1, budget=BUDGET)  # fmt: skip
    result = train(algo="sac", env_id=ENV, n_timesteps=BUDGET, seed=0, eval_freq=-1, save_freq=-1,
                   hyperparams=TINY, log_folder=str(tmp_path / "logs"), env_kwargs={"max_episode_steps": 30},
                   verbose=0, callback=callback)  # fmt: skip
    final_updates = zip_data(result.model_path)["_n_updates"]
    # learning_starts 20: one update per env step after step 20, the last one after step 60's callback.
    assert final_updates == BUDGET - TINY["learning_starts"]
    assert updates_at == {0: 0, EVAL_FREQ: EVAL_FREQ - TINY["learning_starts"] - 1, BUDGET: final_updates}
    assert sorted({r["env_steps"] for r in read_rows(tmp_path / "curve.csv")}) == [0, EVAL_FREQ, BUDGET]


def default_inputs(out: Path, **changes: Any) -> dict[str, Any]:
    """``check_inputs``'s arguments: run_learning_benchmark's defaults (report-only: nothing checked on disk), then ``changes``."""
    import inspect

    from sb3_helios.benchmark import run_learning_benchmark

    inputs = {name: p.default for name, p in inspect.signature(run_learning_benchmark).parameters.items()}
    del inputs["backend_options"]
    return {**inputs, "out_dir": out, "report_only": True, **changes}


def test_the_benchmark_kitchen_has_the_papers_280_step_episodes(tmp_path: Path) -> None:
    from sb3_helios.envs.kitchen import make_kitchen_env

    config = check_inputs(**default_inputs(tmp_path))  # the domain's default_env_kwargs: the env's own episodes
    assert config.env_id == ENV and config.env_kwargs == {"max_episode_steps": 280}
    assert config.train_kwargs == config.eval_kwargs == {"tasks": list(DEFAULT_TASKS), "max_episode_steps": 280}
    assert config.settings()["env_kwargs"] == {"max_episode_steps": 280} and config.dataset == "helios/kitchen-scripted-v2"
    env = make_kitchen_env(**config.env_kwargs)
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample() * 0)
        steps += 1
        assert not terminated
    assert steps == 280
    env.close()
    kettle = check_inputs(**default_inputs(tmp_path, env_kwargs={"max_episode_steps": 280, "tasks": ["kettle"]}))
    assert kettle.train_kwargs == {"tasks": ["kettle"], "max_episode_steps": 280} and kettle.tasks == ["kettle"]


def test_parameter_parsing() -> None:
    per_method = parse_method_params(["bc.bc_epochs:3", "batch_size:64", "sac.batch_size:8"], ["bc", "sac"])
    assert per_method == {"bc": {"bc_epochs": 3, "batch_size": 64}, "sac": {"batch_size": 8}}
    with pytest.raises(HeliosError, match="prefix a key meant for one method"):
        parse_method_params(["bc_epochs:3"], ["bc", "sac"])
    with pytest.raises(HeliosError, match="unknown method 'ppo'"):
        parse_method_params(["ppo.batch_size:3"], ["sac"])
    nested = parse_pretrain_params(["optim.batch_size:64", "helios.dpm.gamma0:2.0"])
    assert nested == {"optim": {"batch_size": 64}, "helios": {"dpm": {"gamma0": 2.0}}}
    assert prior_overrides(nested, "helios") == {"optim": {"batch_size": 64}, "dpm": {"gamma0": 2.0}}
    assert prior_overrides(nested, "spirl") == {"optim": {"batch_size": 64}}
    with pytest.raises(HeliosError, match="SECTION.KEY:VALUE"):
        parse_pretrain_params(["batch_size:64"])


@pytest.mark.parametrize("how", ["kill", "kill -9"])
def test_kill_of_the_bench_process_saves_its_runs(tmp_path: Path, kitchen_dataset, how: str) -> None:
    """``kill <pid>`` (SIGTERM to the parent only) is passed on to the workers, which save as on Ctrl-C.
    ``kill -9`` of the parent reaches them as its death signal: they save, then exit. Either way
    the run queued behind them (seed 1, one worker) does not start."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "killed"
    budget = 30_000  # minutes of training: the kill comes long before the end
    command = [sys.executable, "-m", "sb3_helios.cli", "bench", "--out", str(out), "--methods", "sac", "--seeds", "0", "1",
               "-n", str(budget), "--workers", "1", "--dataset", str(kitchen_dataset.path), "--eval-freq", "10000",
               "--eval-episodes", "1", "--checkpoint-freq", "10000", "--env-kwargs", "max_episode_steps:30",
               "--verbose", "0", "-params", "learning_starts:20", "batch_size:16", "buffer_size:2000",
               "policy_kwargs:dict(net_arch=[32, 32])"]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        monitor = final_zip(out, "sac").parent / "0.monitor.csv"
        deadline = time.monotonic() + 120
        while not (monitor.is_file() and len(monitor.read_text().splitlines()) > 4):  # training is under way
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
            time.sleep(0.2)
        workers = [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and _ppid(p) == proc.pid]
        assert workers
        proc.send_signal(signal.SIGTERM if how == "kill" else signal.SIGKILL)
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == (143 if how == "kill" else -signal.SIGKILL), stderr[-2000:]
        deadline = time.monotonic() + 60
        while any(_ppid(Path(f"/proc/{pid}")) is not None for pid in workers):  # the workers end too
            assert time.monotonic() < deadline, f"workers {workers} still alive"
            time.sleep(0.2)
    finally:
        for pid in [proc.pid, *workers]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    steps = zip_data(final_zip(out, "sac"))["num_timesteps"]
    assert 0 < steps < budget
    assert "Interrupted: saved" in (out / "logs" / "sac_seed0.log").read_text()
    assert not (out / "logs" / "sac_seed1.log").exists() and not (out / "runs" / "sac" / "seed_1").exists()
    spec = RunSpec("sac", 0, budget, str(out / "runs" / "sac" / "seed_0"), "", None, None, {}, {}, {}, 10000, 1,
                   10000, True, False, False, "cpu", 1, 0)  # fmt: skip
    assert run_state(spec) == "resume"
    # The zip carries the training time since the last point (the one at 0 env steps, 0 s), and the
    # resumed run's clock continues from it.
    saved_wall = zip_data(final_zip(out, "sac"))[WALL_TIME_ATTR]
    assert [r["wall_time_s"] for r in read_rows(spec.csv_path)] == [0.0, 0.0] and saved_wall > 0
    model, _ = load_for_evaluation(final_zip(out, "sac"), algo="sac")
    callback = curve_callback(spec)
    callback.init_callback(model)
    callback._env.close()
    assert callback._offset == saved_wall


def _ppid(proc_dir: Path) -> int | None:
    """The parent pid of a live process (``None`` once it is gone or a zombie)."""
    try:
        fields = (proc_dir / "stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] == "Z" else int(fields[1])


def test_late_means_average_each_seeds_last_points() -> None:
    rows = [{"method": "helios", "seed": seed, "mode": mode, "env_steps": 25 * k, "mean_subtasks": float(k + seed)}
            for seed in (0, 1) for mode in ("deterministic", "stochastic") for k in reversed(range(7))]  # fmt: skip
    rows.append({"method": "spirl", "seed": 0, "mode": "deterministic", "env_steps": 150, "mean_subtasks": 9.0})
    # Seed 0's last 5 points are 2..6 (mean 4), seed 1's 3..7 (mean 5), whatever the row order.
    assert late_means(rows, "helios", "deterministic", points=5) == [4.0, 5.0]
    assert late_means(rows, "helios", "deterministic", points=2) == [5.5, 6.5]
    assert late_means(rows, "spirl", "deterministic") == [9.0]  # fewer points than asked: all of them
    assert late_means(rows, "sac", "deterministic") == []


# --------------------------------------------------------------------------- other domains, the registry at run time
def test_a_pointmaze_bench_runs_the_same_flow_and_reports_no_paper_figures(tmp_path: Path, monkeypatch) -> None:
    """``bench --env PointMaze_Large-v3``: the domain's prior config and env, runs named by its env id, a report that
    names PointMaze and scores success, with no paper column; the folder records its env and holds calls to it."""
    from sb3_helios.data.pointmaze_play import MazePlayConfig, collect_pointmaze_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    data = tmp_path / "maze_play"
    collect_pointmaze_dataset(data, episodes=3, progress=False, config=MazePlayConfig(episode_steps=150))
    out, budget = tmp_path / "maze_bench", 200
    tiny_prior = [f"{section}.{key}:{value}" for section, values in PRETRAIN.items() for key, value in values.items()]
    argv = ["bench", "--out", str(out), "--methods", "helios", "sac", "--seeds", "0", "-n", str(budget), "--dataset",
            str(data), "--workers", "2", "--pretrain-epochs", "1", "--pretrain-params", *tiny_prior, "--eval-freq", "100",
            "--eval-episodes", "1", "--env-kwargs", "max_episode_steps:50", "--checkpoint-freq", "100", "--verbose", "0",
            "--final-episodes", str(FINAL_EPISODES), "-params", *(f"{k}:{v}" for k, v in TINY.items())]  # fmt: skip
    assert main([*argv, "--env", MAZE]) == 0
    for method, agent_steps in (("helios", budget // 10), ("sac", budget)):  # skills of L = 10 for helios
        run = out / "runs" / method / "seed_0" / method / f"{MAZE}_1"
        assert zip_data(run / f"{MAZE}.zip")["num_timesteps"] == agent_steps
        assert yaml.safe_load((run / MAZE / "args.yml").read_text())["env"] == MAZE
    assert "config pointmaze)" in (out / "logs" / "pretrain_helios.log").read_text()  # the domain's prior config
    rows = read_rows(out / "evaluations.csv")
    assert sorted({r["env_steps"] for r in rows}) == [0, 100, 200] and {r["method"] for r in rows} == {"helios", "sac"}
    assert all(r["mean_subtasks"] == r["success_rate"] for r in rows)  # one task: success
    settings = yaml.safe_load((out / SETTINGS_NAME).read_text())
    assert settings["env_id"] == MAZE and settings["tasks"] == settings["eval_tasks"] == ["success"]
    assert settings["env_kwargs"] == {"max_episode_steps": 50}
    md = (out / "results.md").read_text()
    assert md.startswith(f"# Learning benchmark: {MAZE}\n") and "Task: PointMaze (Large, far corners)" in md
    assert "| helios | 1 | 200 |" in md and "| sac | 1 | 200 |" in md and "success det. (%)" in md
    for paper in ("paper (1.5M", "Paper (HELIOS", "> 3.7", "not comparable", "the paper's Fig. 3", "zero-shot", "subtasks"):
        assert paper not in md, paper
    assert "| helios | helios | pretrained here" in md
    # The folder holds PointMaze runs: a call without --env (the kitchen) is refused, naming the env.
    with pytest.raises(HeliosError, match=f"env_id: '{MAZE}' -> '{ENV}'"):
        run_learning_benchmark(out, ["sac"], [0], budget, dataset=data, verbose=0)
    # ... while --report-only reads the recorded env, as the same call with --env does.
    assert main(["bench", "--out", str(out), "--report-only", "--verbose", "0"]) == 0
    assert (out / "results.md").read_text() == md.split("\n\n## This invocation")[0] + "\n"
    assert main([*argv, "--env", MAZE]) == 0  # a second invocation: both runs done
    assert "| helios | 0 | done |" in (out / "results.md").read_text()


def test_a_bench_yml_without_an_env_id_is_a_kitchen_bench(tmp_path: Path) -> None:
    """Folders benchmarked before env ids were recorded: they resume as the kitchen, and refuse another env."""
    out = tmp_path / "old"
    (out / "runs" / "sac" / "seed_0").mkdir(parents=True)
    write_rows([], out / "runs" / "sac" / "seed_0" / "evaluations.csv")  # a result made with these settings
    old = {"dataset": "helios/kitchen-scripted-v2", "methods": ["sac"], "seeds": [0]}
    (out / SETTINGS_NAME).write_text(yaml.safe_dump(old))
    check_settings(out, {**old, "env_id": ENV})
    assert yaml.safe_load((out / SETTINGS_NAME).read_text())["env_id"] == ENV  # recorded from now on
    (out / SETTINGS_NAME).write_text(yaml.safe_dump(old))
    with pytest.raises(HeliosError, match=f"env_id: '{ENV}' -> '{MAZE}'"):
        check_settings(out, {**old, "env_id": MAZE})


def test_inputs_follow_the_domain(tmp_path: Path) -> None:
    """PointMaze: its kwargs and dataset by default, no --tasks, and a given prior must fit its dims."""
    from sb3_helios.benchmark import check_given_prior

    config = check_inputs(**default_inputs(tmp_path, env_id=MAZE, methods=["helios", "sac"]))
    assert config.env_kwargs == config.train_kwargs == {"max_episode_steps": 800} and config.tasks == ["success"]
    assert config.dataset == "helios/pointmaze-large-v0" and config.needed == ["helios"]
    with pytest.raises(HeliosError, match=f"--eval-tasks is for envs with a task list; {MAZE} has none"):
        check_inputs(**default_inputs(tmp_path, env_id=MAZE, eval_tasks=["kettle"]))
    with pytest.raises(
        HeliosError, match=f"--prior-helios 'kitchen-helios' has obs_dim=59, action_dim=9; {MAZE} needs 4 and 2"
    ):
        check_given_prior("helios", "kitchen-helios", MAZE)
    with pytest.raises(HeliosError, match="unknown env id 'Nope-v0'"):
        check_inputs(**default_inputs(tmp_path, env_id="Nope-v0"))


def test_the_bench_reads_the_method_registry_when_it_runs(tmp_path: Path) -> None:
    """A method registered after the benchmark was imported: a default method, -params, its prior, the CLI's list."""
    from sb3_helios.benchmark import PRIOR_OF, prior_of
    from sb3_helios.benchmark.report import method_colours
    from sb3_helios.cli import build_parser
    from sb3_helios.methods import MethodSpec, register_method, unregister_method

    register_method(MethodSpec("toy_ssp", "sb3_helios.helios_sac:HeliosSAC", "skill", "helios", prior="spirl",
                               model_kwargs={"regularization": "entropy"}))  # fmt: skip
    try:
        assert default_methods()[-1] == "toy_ssp" and prior_of("toy_ssp") == PRIOR_OF["toy_ssp"] == "spirl"
        assert parse_method_params(["toy_ssp.batch_size:8"], ["toy_ssp"]) == {"toy_ssp": {"batch_size": 8}}
        assert "toy_ssp" in method_colours()
        args = build_parser().parse_args(["bench"])
        assert args.methods == list(default_methods()) and args.env == ENV and args.n_timesteps == 1_500_000
    finally:
        unregister_method("toy_ssp")
    assert "toy_ssp" not in default_methods() and "toy_ssp" not in PRIOR_OF


def test_the_final_table_reads_seeds_with_sample_std_and_each_seeds_last_points() -> None:
    from sb3_helios.benchmark.final import final_table

    finals = [{"method": "helios", "seed": seed, "mode": "stochastic", "mean_subtasks": value, "episodes": 50}
              for seed, value in ((0, 3.0), (1, 2.0), (2, 4.0))]  # fmt: skip
    curve = [{"method": "helios", "seed": seed, "mode": "stochastic", "env_steps": step, "mean_subtasks": float(step + seed)}
             for seed in (0, 1, 2) for step in range(8)]  # fmt: skip
    (row,) = final_table(finals, curve, last=5)
    assert row["seeds"] == [0, 1, 2] and row["final"] == pytest.approx((3.0, 1.0))  # std with ddof 1
    # Seed k's last 5 points are steps 3..7 (+ k): mean 5 + k; over seeds 6 ± 1.
    assert row["last"] == pytest.approx((6.0, 1.0))
