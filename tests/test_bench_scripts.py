"""The bench scripts that publish results: what they refuse and what they copy."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_publish_learning_refuses_a_bare_zip_seeds_and_takes_no_zips(capsys: pytest.CaptureFixture) -> None:
    publish = _load("publish_learning")
    # A bare --zip-seeds once parsed as "no seeds": the report then named zips that were never copied.
    with pytest.raises(SystemExit) as err:
        publish.parse_args(["src", "dst", "--zip-seeds"])
    assert err.value.code == 2 and "expected at least one argument" in capsys.readouterr().err
    assert publish.parse_args(["src", "dst"]).zip_seeds == [0]
    assert publish.parse_args(["src", "dst", "--zip-seeds", "0", "2"]).zip_seeds == [0, 2]
    assert publish.parse_args(["src", "dst", "--no-zips"]).zip_seeds == []


def test_publish_learning_refuses_a_seed_without_a_finished_run(tmp_path: Path) -> None:
    publish = _load("publish_learning")
    (tmp_path / "runs" / "helios" / "seed_0").mkdir(parents=True)  # started, never finished
    with pytest.raises(SystemExit, match=r"no finished run of seed\(s\) \[0\]"):
        publish.final_zips(tmp_path, {0})
    assert publish.final_zips(tmp_path, set()) == {}


@pytest.mark.parametrize("env_id", ["FrankaKitchen-v1", "PointMaze_Large-v3"])
def test_publish_learning_finds_the_final_zip_of_a_finished_run(tmp_path: Path, env_id: str) -> None:
    import json
    import zipfile

    import yaml

    from sb3_helios.benchmark import run_dir_of

    publish = _load("publish_learning")
    if env_id != "FrankaKitchen-v1":  # a bench of another domain records its env (one without: the kitchen)
        (tmp_path / "bench.yml").write_text(yaml.safe_dump({"env_id": env_id, "methods": ["spirl"]}))
    for seed, steps in ((0, 100), (1, 40)):  # seed 1 stopped short of its budget
        run_dir = run_dir_of(tmp_path / "runs" / "spirl" / f"seed_{seed}", "spirl", env_id)
        (run_dir / env_id).mkdir(parents=True)
        (run_dir / env_id / "args.yml").write_text(yaml.safe_dump({"agent_timesteps": 100}))
        with zipfile.ZipFile(run_dir / f"{env_id}.zip", "w") as archive:
            archive.writestr("data", json.dumps({"num_timesteps": steps}))
    found = publish.final_zips(tmp_path, {0})
    assert list(found) == [("spirl", 0)] and found["spirl", 0].name == f"{env_id}.zip"
    with pytest.raises(SystemExit, match=r"seed\(s\) \[1\]"):
        publish.final_zips(tmp_path, {0, 1})


def test_compare_curves_takes_its_statistics_from_the_benchmark() -> None:
    from sb3_helios.benchmark import stats

    compare = _load("compare_curves")  # its imports resolve (sb3_helios.benchmark.stats, not the old bench_stats)
    assert compare.method_gaps is stats.method_gaps and compare.gap_table is stats.gap_table


def test_portable_records_leave_no_path_of_this_machine_in_a_published_bench(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bench copied beside its prior: relative paths stay, a mapped absolute one is rebased, written_in goes."""
    import sys

    import yaml

    spec = importlib.util.spec_from_file_location("portable_records", BENCH / "portable_records.py")
    portable = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "portable_records", portable)  # (its dataclasses look their module up)
    spec.loader.exec_module(portable)
    from sb3_helios.benchmark import read_settings, write_settings

    runs, published = tmp_path / "runs", tmp_path / "repo" / "results"
    for root in (runs, published):
        (root / "prior").mkdir(parents=True)
        (root / "prior" / "skill_model.pt").write_bytes(b"weights")
    write_settings(runs / "bench", {"priors": {"helios": str(runs / "prior" / "skill_model.pt")},
                                    "dataset": str(runs / "data")})  # fmt: skip
    (published / "bench").mkdir()
    (published / "bench" / "bench.yml").write_text((runs / "bench" / "bench.yml").read_text())  # as cp does
    portable.portable(published / "bench", [(str(runs), str(published))])
    record = yaml.safe_load((published / "bench" / "bench.yml").read_text())
    assert "written_in" not in record and record["priors"] == {"helios": "../prior/skill_model.pt"}
    assert read_settings(published / "bench")["priors"]["helios"] == str(published / "prior" / "skill_model.pt")
    assert "written_in" in yaml.safe_load((runs / "bench" / "bench.yml").read_text())  # (a bench of this machine)


def test_final_eval_takes_only_the_runs_whose_final_zip_holds_the_budget(tmp_path: Path, capsys) -> None:
    import json
    import zipfile

    import yaml

    from sb3_helios.benchmark import run_dir_of
    from sb3_helios.envs.kitchen import KITCHEN_ENV_ID

    final_eval = _load("final_eval")
    settings = {"env_id": KITCHEN_ENV_ID, "methods": ["helios"], "seeds": [0, 1, 2], "n_timesteps": 1000}
    for seed, skills in ((0, 100), (1, 99)):  # seed 1: a Ctrl-C's final zip, one skill short; seed 2: never started
        run_dir = run_dir_of(tmp_path / "runs" / "helios" / f"seed_{seed}", "helios")
        (run_dir / KITCHEN_ENV_ID).mkdir(parents=True)
        (run_dir / KITCHEN_ENV_ID / "args.yml").write_text(yaml.safe_dump({"skill_horizon": 10}))
        with zipfile.ZipFile(run_dir / f"{KITCHEN_ENV_ID}.zip", "w") as archive:
            archive.writestr("data", json.dumps({"num_timesteps": skills}))
    runs = final_eval.finished_runs(tmp_path, settings, None, None)
    assert [(method, seed) for method, seed, _ in runs] == [("helios", 0)] and runs[0][2].name == f"{KITCHEN_ENV_ID}.zip"
    assert capsys.readouterr().out.splitlines() == [
        "helios seed 1: not finished (final zip: 99 agent steps; budget 1000 env steps); skipped",
        "helios seed 2: not finished (final zip: 0 agent steps; budget 1000 env steps); skipped",
    ]
    (run_dir_of(tmp_path / "runs" / "helios" / "seed_0", "helios") / KITCHEN_ENV_ID / "args.yml").write_text("[: not yaml")
    assert final_eval.finished_runs(tmp_path, settings, None, [0]) == []  # a damaged run folder: the bench retrains it


def test_final_eval_builds_the_benchs_own_evaluation_env_for_each_domain() -> None:
    from sb3_helios.benchmark.settings import recorded_eval_kwargs

    kitchen = {"env_id": "FrankaKitchen-v1", "tasks": ["kettle"], "eval_tasks": ["kettle", "microwave"],
               "env_kwargs": {"max_episode_steps": 280}}  # fmt: skip
    assert recorded_eval_kwargs(kitchen) == {"tasks": ["kettle", "microwave"], "max_episode_steps": 280}
    assert recorded_eval_kwargs({**kitchen, "eval_tasks": None})["tasks"] == ["kettle"]  # as the bench: the training tasks
    # A task-less domain records its one task, 'success', which is no --tasks value.
    maze = {"env_id": "PointMaze_Large-v3", "tasks": ["success"], "eval_tasks": ["success"], "env_kwargs": {}}
    assert recorded_eval_kwargs(maze) == {"max_episode_steps": 800}


def _run_script(tmp_path: Path, script: str, *args: str) -> tuple[int, list[str]]:
    """Run a bench shell script with a recording ``helios-sb3`` first on PATH, HOME in ``tmp_path``: (rc, its calls).

    The script's own logic (which prior, resume or not, which bench flags) is what is tested; the commands it calls
    have their own tests.
    """
    import os
    import stat
    import subprocess

    bin_dir, runs = tmp_path / "bin", tmp_path / "helios-runs"
    bin_dir.mkdir(exist_ok=True)
    runs.mkdir(exist_ok=True)
    recorder = bin_dir / "helios-sb3"
    recorder.write_text(f'#!/bin/bash\necho "$*" >> {tmp_path / "calls.txt"}\n')
    recorder.chmod(recorder.stat().st_mode | stat.S_IEXEC)
    env = {**os.environ, "HOME": str(tmp_path), "PATH": f"{bin_dir}:{os.environ['PATH']}",
           "MINARI_DATASETS_PATH": str(tmp_path / "datasets")}  # fmt: skip
    done = subprocess.run(["bash", str(BENCH / script), *args], env=env, capture_output=True, text=True, timeout=60)
    calls = tmp_path / "calls.txt"
    lines = calls.read_text().splitlines() if calls.is_file() else []
    calls.unlink(missing_ok=True)
    return done.returncode, lines


def test_pointmaze_benchmark_script_runs_each_method_apart_and_resumes_its_prior(tmp_path: Path) -> None:
    rc, calls = _run_script(tmp_path, "pointmaze_benchmark.sh", "sac", "1")
    assert rc == 0 and len(calls) == 1  # no data, no prior
    assert calls[0].startswith(f"bench --out {tmp_path}/helios-runs/bench_maze_sac --methods sac --env PointMaze_Large-v3 "
                               "--seeds 1 -n 500000 ") and calls[0].endswith("-params sac.train_freq:10")  # fmt: skip
    # helios, no data yet: collect, pretrain from nothing, then its own bench folder on its prior, seeds 0 1 2.
    rc, calls = _run_script(tmp_path, "pointmaze_benchmark.sh", "helios")
    assert rc == 0 and [c.split()[0] for c in calls] == ["collect", "pretrain", "bench"]
    assert "--config pointmaze --out prior_maze_helios" in calls[1] and "--resume" not in calls[1]
    assert "--out " + str(tmp_path / "helios-runs/bench_maze_helios") + " --methods helios" in calls[2]
    assert "--seeds 0 1 2 " in calls[2] and calls[2].endswith(
        "--prior-helios prior_maze_helios/skill_model.pt --dataset helios/pointmaze-large-v0"
    )
    # spirl with the data there and a checkpoint: its prior resumes, then its bench.
    (tmp_path / "datasets/helios/pointmaze-large-v0/data").mkdir(parents=True)
    (tmp_path / "datasets/helios/pointmaze-large-v0/data/metadata.json").write_text("{}")
    (tmp_path / "helios-runs/prior_maze_spirl").mkdir()
    (tmp_path / "helios-runs/prior_maze_spirl/checkpoint.pt").write_bytes(b"")
    rc, calls = _run_script(tmp_path, "pointmaze_benchmark.sh", "prior", "spirl")
    assert rc == 0 and calls == ["pretrain --out prior_maze_spirl --resume --threads 1 --no-progress"]
    assert _run_script(tmp_path, "pointmaze_benchmark.sh", "td3")[0] == 2
