"""Scripted kitchen play data: the skills, the Minari dataset they produce, replay, bad input."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_INDICES

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.card import card_markdown, dataset_card
from sb3_helios.data.d4rl_plans import MIXED_PLANS, links
from sb3_helios.data.kitchen_collect import (
    DATASET_PROFILES,
    DEFAULT_DATASET_ID,
    DEFAULT_EPISODE_STEPS,
    PLAY_PROFILES,
    PlayConfig,
    collect_dataset,
    ensure_default_dataset,
    make_play_env,
    play_config,
    play_episode,
    played_tasks,
    profile_for,
)
from sb3_helios.data.kitchen_controller import CartesianController
from sb3_helios.data.kitchen_skills import DEFAULT_PACE, PACES, SKILL_STEP_BUDGET, get_pace, make_skill, task_done
from sb3_helios.data.minari_io import is_dataset_id, load_collected, resolve_output
from sb3_helios.data.play_pool import episode_seed
from sb3_helios.envs.kitchen import DEFAULT_TASKS, KITCHEN_TASKS, make_kitchen_env

warnings.filterwarnings("ignore", module="gymnasium")


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.mark.parametrize("task", KITCHEN_TASKS)
def test_skill_completes_task(task):
    env = make_play_env([task], episode_steps=400)
    for seed in range(3):
        env.reset(seed=seed)
        skill = make_skill(task, CartesianController(env), rng=np.random.default_rng(seed))
        completed, steps = [], 0
        for action in skill.run():
            assert action.shape == (9,) and np.all(np.abs(action) <= 1.0)
            _, _, _, _, info = env.step(action)
            completed = info["episode_task_completions"]
            steps += 1
        assert task in completed, f"{task} not completed for seed {seed}"
        assert steps <= SKILL_STEP_BUDGET[task]
    env.close()


def test_nominal_benchmark_chain_fits_the_env_episode():
    """The default (v2) scripts do the 4 benchmark tasks, noise-free, inside FrankaKitchen-v1's 280 steps."""
    order = ("light switch", "kettle", "microwave", "bottom burner")  # one of the slower orders
    env = make_kitchen_env(tasks=DEFAULT_TASKS, max_episode_steps=280)
    env.reset(seed=0)
    controller = CartesianController(env)
    rng = np.random.default_rng(0)
    done, steps, ended = 0, 0, False
    for task in order:
        for action in make_skill(task, controller, rng=rng, randomize=False).run():
            _, reward, term, trunc, _ = env.step(action)
            done, steps = done + int(round(reward)), steps + 1
            if term or trunc:
                ended = True
                break
        if ended:
            break
    env.close()
    assert done == 4 and steps <= 280, (done, steps)


def test_dataset_versions_map_to_profiles():
    assert DEFAULT_DATASET_ID == "helios/kitchen-scripted-v2" and DEFAULT_PACE == "v2"
    assert profile_for("helios/kitchen-scripted-v1") == "v1" and profile_for(DEFAULT_DATASET_ID) == "v2"
    assert profile_for("helios/other-v0") == "v2" and profile_for("/tmp/some/dir") == "v2"
    assert set(DATASET_PROFILES.values()) <= set(PLAY_PROFILES) and {c.pace for c in PLAY_PROFILES.values()} <= set(PACES)
    assert profile_for("helios/kitchen-mixed-v0") == "mixed" and play_config("mixed").episode_steps == 450
    v1, v2 = play_config("v1"), play_config("v2")
    # v1: the original scripts and 450-step episodes, exactly as helios/kitchen-scripted-v1 was made.
    assert (v1.pace, v1.episode_steps, v1.explore_prob, v1.speed_range, v1.explore_steps) == (
        "v1",
        450,
        0.5,
        (0.85, 1.2),
        (6, 20),
    )
    assert get_pace("v1").typical_steps["kettle"] == 140 and get_pace("v1").knob_stop == (0.12, 0.2)
    assert v2.pace == "v2" and v2.episode_steps == DEFAULT_EPISODE_STEPS == 280
    assert play_config("v1", tasks=["kettle"], episode_steps=300).episode_steps == 300
    with pytest.raises(HeliosError, match="valid profiles"):
        play_config("v9")
    with pytest.raises(HeliosError, match="valid paces"):
        get_pace("v9")


def test_v1_profile_regenerates_v1_episode():
    """Episode 1 of seed 0 under the v1 profile is the v1 dataset's (201 steps, light switch then microwave)."""
    config = play_config("v1")
    env = make_play_env(config.tasks, config.episode_steps)
    ep = play_episode(env, 1, episode_seed(0, 1), config)
    env.close()
    assert ep.steps == 201 and ep.attempted == ep.completed == ["light switch", "microwave"]


def test_play_episode_fixed_chain():
    config = play_config("v2", episode_steps=280)
    env = make_play_env(config.tasks, config.episode_steps)
    ep = play_episode(env, 0, 11, config, chain=["bottom burner", "light switch"])
    env.close()
    assert ep.attempted == ["bottom burner", "light switch"] and ep.steps <= 280


def _episode_seeds(dataset):
    meta = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
    return [m["seed"] for m in meta], meta


def test_collect_by_id_loads_and_replays(minari_root):
    import minari

    summary = collect_dataset("helios/test-v0", episodes=3, seed=3, episode_steps=220, progress=False)
    assert (minari_root / "helios" / "test-v0" / "data" / "main_data.hdf5").is_file()
    assert json.loads((minari_root / "helios" / "test-v0" / "collect_summary.json").read_text())["episodes"] == 3
    dataset = minari.load_dataset("helios/test-v0")
    assert dataset.total_episodes == 3 and dataset.total_steps == summary["steps"]
    assert set(dataset.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    assert dataset.action_space.shape == (9,)
    seeds, meta = _episode_seeds(dataset)
    assert seeds == [episode_seed(3, i) for i in range(3)]
    env = dataset.recover_environment()
    assert env.spec.max_episode_steps == 220
    assert env.spec.kwargs["remove_task_when_completed"] is False
    for episode, seed, m in zip(dataset.iterate_episodes(), seeds, meta):
        actions = episode.actions
        assert 0 < len(actions) <= 220 and np.all(np.abs(actions) <= 1.0)
        assert episode.truncations[-1] and not episode.terminations.any()
        assert episode.observations["observation"].shape == (len(actions) + 1, 59)
        assert set(json.loads(m["tasks_completed"])) <= set(KITCHEN_TASKS)
        obs, _ = env.reset(seed=seed)
        replay = [obs["observation"].copy()]
        rewards = []
        for action in actions:
            obs, reward, *_ = env.step(action)
            replay.append(obs["observation"].copy())
            rewards.append(reward)
        np.testing.assert_allclose(np.asarray(replay), episode.observations["observation"], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(np.asarray(rewards), episode.rewards)
        kettle = episode.observations["achieved_goal"]["kettle"]
        assert kettle.shape == (len(actions) + 1, 7)
    # Some task got done somewhere, and the rewards say so.
    assert sum(r["successes"] for r in summary["per_task"].values()) > 0
    assert max(ep.rewards.max() for ep in dataset.iterate_episodes()) >= 1


def test_collect_to_path_is_independent_of_workers(tmp_path, minari_root):
    config = PlayConfig(tasks=("light switch", "bottom burner"), episode_steps=160)
    a = collect_dataset(tmp_path / "one", episodes=2, seed=5, workers=1, progress=False, config=config)
    b = collect_dataset(tmp_path / "two", episodes=2, seed=5, workers=2, progress=False, config=config)
    assert a["steps"] == b["steps"]
    da, db = load_collected(tmp_path / "one"), load_collected(str(tmp_path / "two"))
    for ea, eb in zip(da.iterate_episodes(), db.iterate_episodes()):
        np.testing.assert_array_equal(ea.actions, eb.actions)
        np.testing.assert_array_equal(ea.observations["observation"], eb.observations["observation"])
    # An existing dataset is kept unless --force.
    with pytest.raises(HeliosError, match="--force"):
        collect_dataset(tmp_path / "one", episodes=1, seed=0, progress=False, config=config)
    c = collect_dataset(tmp_path / "one", episodes=1, seed=9, force=True, progress=False, config=config)
    assert c["episodes"] == 1 and load_collected(tmp_path / "one").total_episodes == 1
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temp leftovers


def test_play_episode_records_chain():
    config = PlayConfig(tasks=("microwave", "light switch"), episode_steps=300)
    env = make_play_env(config.tasks, config.episode_steps)
    ep = play_episode(env, 0, 123, config)
    assert ep.attempted and set(ep.attempted) <= set(config.tasks)
    assert ep.infos["skill"].shape == (ep.steps + 1,)
    assert ep.infos["tasks_completed"].shape == (ep.steps + 1, 2)
    skills_used = {KITCHEN_TASKS[i] for i in np.unique(ep.infos["skill"]) if i >= 0}
    assert skills_used == set(ep.attempted)
    assert ep.steps <= 300


def test_output_resolution(minari_root, tmp_path):
    assert is_dataset_id("helios/kitchen-scripted-v0")
    assert not is_dataset_id("./helios/kitchen-scripted-v0") and not is_dataset_id("/tmp/x")
    dataset_id, path, is_id = resolve_output("helios/x-v1")
    assert is_id and path == minari_root / "helios" / "x-v1" and dataset_id == "helios/x-v1"
    dataset_id, path, is_id = resolve_output(tmp_path / "plain")
    assert not is_id and path == tmp_path / "plain" and dataset_id.endswith("plain-v0")


def test_ensure_default_dataset_generates_once(minari_root):
    dataset_id = ensure_default_dataset(episodes=1, dataset_id="helios/tiny-v0", workers=1, progress=False)
    data = minari_root / "helios" / "tiny-v0" / "data" / "main_data.hdf5"
    stamp = data.stat().st_mtime_ns
    assert ensure_default_dataset(episodes=5, dataset_id=dataset_id, progress=False) == dataset_id
    assert data.stat().st_mtime_ns == stamp
    assert load_collected(dataset_id).total_episodes == 1


def test_bad_input(tmp_path, minari_root):
    from sb3_helios.cli import main

    with pytest.raises(HeliosError, match="valid tasks are"):
        collect_dataset(tmp_path / "d", episodes=1, tasks=["toaster"], progress=False)
    with pytest.raises(HeliosError, match="--episodes"):
        collect_dataset(tmp_path / "d", episodes=0, progress=False)
    with pytest.raises(HeliosError, match="cannot fit"):
        collect_dataset(tmp_path / "d", episodes=1, tasks=["kettle"], episode_steps=60, progress=False)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("keep me")
    with pytest.raises(HeliosError, match="not a dataset"):
        collect_dataset(tmp_path / "busy", episodes=1, progress=False)
    assert main(["collect", "--out", str(tmp_path / "d"), "--episodes", "-1"]) == 2
    assert main(["collect", "--out", str(tmp_path / "d"), "--tasks", "oven"]) == 2
    assert main(["collect", "--out", str(tmp_path / "d"), "--profile", "v9"]) == 2
    assert not (tmp_path / "d").exists()


def test_collect_passes_a_collector_only_the_flags_it_takes(tmp_path, capsys, monkeypatch):
    """A flag the domain's collector does not take is refused in one line naming its env; the rest reach it as given."""
    from sb3_helios import domains
    from sb3_helios.cli import main

    maze = ["--env", "PointMaze_Large-v3", "--out", str(tmp_path / "m")]
    assert main(["collect", *maze, "--profile", "v2"]) == 2
    assert main(["collect", "--out", "helios/pointmaze-large-v0", "--tasks", "kettle", "--episode-steps", "100"]) == 2
    takes = "PointMaze_Large-v3's takes: --episodes, --seed, --workers, --force, --no-progress"
    assert capsys.readouterr().err.splitlines() == [
        f"error: --profile is for FrankaKitchen-v1's collector; {takes}",
        f"error: --tasks, --episode-steps are for FrankaKitchen-v1's collector; {takes}",
    ]
    assert not (tmp_path / "m").exists()
    calls = []
    monkeypatch.setattr(domains.DomainSpec, "collect", lambda self, out, **kwargs: calls.append((self.env_id, out, kwargs)))
    assert main(["collect", *maze, "--episodes", "3", "--no-progress"]) == 0
    assert main(["collect", "--out", str(tmp_path / "k"), "--tasks", "kettle", "--profile", "v1", "--force"]) == 0
    assert calls == [
        ("PointMaze_Large-v3", str(tmp_path / "m"), {"episodes": 3, "progress": False}),
        ("FrankaKitchen-v1", str(tmp_path / "k"), {"tasks": ["kettle"], "profile": "v1", "force": True}),
    ]


def test_a_domain_whose_collector_cannot_be_imported_breaks_only_its_own_collect(tmp_path, capsys):
    """Every other command still parses; ``collect --env`` on that domain says why in one line."""
    from sb3_helios.cli import main
    from sb3_helios.domains import DomainSpec, register_domain, unregister_domain

    register_domain(DomainSpec(name="broken", env_id="Pendulum-v1", factory="gymnasium:make",
                               collector="no_such_module_for_sb3_helios:collect"))  # fmt: skip
    try:
        assert main(["collect", "--env", "FrankaKitchen-v1", "--out", str(tmp_path / "d"), "--episodes", "-1"]) == 2
        assert capsys.readouterr().err.strip() == "error: --episodes must be > 0, got -1"
        assert main(["collect", "--env", "Pendulum-v1", "--out", str(tmp_path / "p")]) == 2
        assert capsys.readouterr().err.strip() == (
            "error: Pendulum-v1's collector 'no_such_module_for_sb3_helios:collect' cannot be imported "
            "(ModuleNotFoundError: No module named 'no_such_module_for_sb3_helios'); fix its DomainSpec.collector "
            "or the module's install"
        )
    finally:
        unregister_domain("broken")
    assert not (tmp_path / "d").exists() and not (tmp_path / "p").exists()


@pytest.mark.parametrize(
    ("source", "why"),
    [("raise RuntimeError('simulator build mismatch')", "(RuntimeError: simulator build mismatch)"),
     ("def collect(:", "(SyntaxError: "), ("collect = 3", "is not a function")],
)  # fmt: skip
def test_any_failure_of_a_collectors_module_leaves_the_other_commands_working(tmp_path, capsys, monkeypatch, source, why):
    from sb3_helios.cli import main
    from sb3_helios.domains import DomainSpec, register_domain, unregister_domain

    (tmp_path / "bad_collector_for_sb3_helios.py").write_text(source + "\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    register_domain(DomainSpec(name="broken", env_id="Pendulum-v1", factory="gymnasium:make",
                               collector="bad_collector_for_sb3_helios:collect"))  # fmt: skip
    try:
        assert main(["train", "--algo", "sac", "-n", "-5"]) == 2  # parsed, then refused for its own reason
        assert "bad_collector" not in capsys.readouterr().err
        assert main(["collect", "--env", "Pendulum-v1", "--out", str(tmp_path / "p")]) == 2
        assert why in capsys.readouterr().err
    finally:
        unregister_domain("broken")


def test_the_collect_parser_imports_no_simulator():
    """``helios-sb3 --help`` reads the collectors' signatures and options without importing MuJoCo."""
    import subprocess
    import sys

    code = "import sys; from sb3_helios.cli import build_parser; build_parser(); print(sorted({'mujoco', 'gymnasium_robotics'} & set(sys.modules)))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


# --- the mixed-like profile: D4RL kitchen-mixed's plans, the target chain never played in full
def test_mixed_plans_never_play_the_target_chain_but_every_link_of_it():
    assert len(MIXED_PLANS) == 25 and len(set(MIXED_PLANS)) == 24  # one plan is held by two folders
    assert all(len(plan) == 4 and len(set(plan)) == 4 for plan in MIXED_PLANS)
    assert not any(set(DEFAULT_TASKS) <= set(plan) for plan in MIXED_PLANS)
    target_links = links(DEFAULT_TASKS)
    shown = {pair for plan in MIXED_PLANS for pair in links(plan)}
    assert set(target_links) <= shown
    assert any(plan[:3] == DEFAULT_TASKS[:3] for plan in MIXED_PLANS)  # microwave > kettle > bottom burner
    assert set(played_tasks(play_config("mixed"))) == set(KITCHEN_TASKS)  # the "zero-shot" objects are in the data


def test_mixed_profile_plays_one_plan_in_order_on_a_tiny_budget(minari_root):
    config = play_config("mixed", episode_steps=170)  # a tiny budget: plans are cut where the episode ends
    summary = collect_dataset("helios/kitchen-mixed-tiny-v0", episodes=3, seed=5, progress=False, config=config)
    assert list(summary["per_task"]) == list(DEFAULT_TASKS) + ["top burner", "slide cabinet", "hinge cabinet"]
    for record in summary["episodes_index"]:
        assert any(tuple(record["attempted"]) == plan[: len(record["attempted"])] for plan in MIXED_PLANS)
        assert record["attempted"] and record["steps"] <= 170
    dataset = load_collected("helios/kitchen-mixed-tiny-v0")
    # As in D4RL's kitchen-mixed, the goals (and rewards) are the 4 target tasks only.
    assert set(dataset.observation_space["desired_goal"].spaces) == set(DEFAULT_TASKS)
    assert dataset.env_spec.kwargs["remove_task_when_completed"] is False
    card = dataset_card(summary, DEFAULT_TASKS)
    assert sum(card["plans"].values()) == 3 and card["episodes_completing_all_targets"] == 0
    assert "## Plans (task orders played)" in card_markdown(card)


def test_off_goal_tasks_are_scored_by_the_env_rule():
    """A chain task the env has no goal for is counted done by the env's threshold on the true state."""
    config = play_config("v2", episode_steps=120)
    env = make_play_env(("light switch",), config.episode_steps)
    ep = play_episode(env, 0, 4, config, chain=["slide cabinet", "light switch"])
    slide = env.unwrapped.data.qpos[OBS_ELEMENT_INDICES["slide cabinet"]]
    env.close()
    assert ep.attempted == ["slide cabinet", "light switch"]
    assert ("slide cabinet" in ep.completed) == task_done(env.unwrapped.data, "slide cabinet") and slide[0] > 0.07


def test_card_counts_links_and_the_target_in_order():
    summary = {
        "dataset_id": "x/y-v0",
        "episodes": 3,
        "steps": 30,
        "mean_episode_steps": 10.0,
        "per_task": {},
        "episodes_index": [
            {"attempted": ["a", "b", "c"], "completed": ["a", "b", "c"], "steps": 10},
            {"attempted": ["b", "a", "c"], "completed": ["b", "a", "c"], "steps": 12},
            {"attempted": ["a", "x", "c"], "completed": ["a", "c"], "steps": 8},
        ],
    }
    card = dataset_card(summary, ["a", "b", "c"])
    assert card["target_links"] == {"a > b": 1, "b > c": 1}
    assert card["episodes_completing_all_targets"] == 2 and card["episodes_completing_target_in_order"] == 1
    assert card["transitions"]["a > c"] == 2 and card["plans"] == {"a > b > c": 1, "b > a > c": 1, "a > x > c": 1}
    assert card["max_episode_steps"] == 12 and card["episodes_by_tasks_completed"] == {2: 1, 3: 2}


def test_the_committed_mixed_card_never_completes_the_target_and_shows_every_link():
    """The published helios/kitchen-mixed-v0 (600 episodes): the target chain is never done, each of its links is."""
    card = json.loads(
        (Path(__file__).resolve().parents[1] / "bench" / "results" / "kitchen_mixed_v0" / "card.json").read_text()
    )
    assert card["dataset_id"] == "helios/kitchen-mixed-v0" and card["episodes"] == 600
    assert card["target"] == list(DEFAULT_TASKS) and card["episodes_completing_all_targets"] == 0
    assert set(card["target_links"]) == {f"{a} > {b}" for a, b in links(DEFAULT_TASKS)}
    assert all(n > 0 for n in card["target_links"].values())
    assert sum(card["plans"].values()) == 600 and set(card["plans"]) == {" > ".join(p) for p in MIXED_PLANS}


def test_collect_off_a_terminal_prints_progress_lines_and_always_its_summary_line(tmp_path, minari_root, capsys):
    from sb3_helios.cli import main
    from sb3_helios.data.play_pool import PlainProgress

    out = tmp_path / "d"
    assert main(["collect", "--out", str(out), "--episodes", "2", "--episode-steps", "220"]) == 0
    lines = capsys.readouterr().out.splitlines()  # captured: not a terminal
    assert [line.split(": ")[1].split(",")[0] for line in lines if line.startswith("collecting (")] == [
        "1/2 episodes",
        "2/2 episodes",
    ]
    assert lines[-1].endswith(str(out)) and ": 2 episodes, " in lines[-1]  # after the table
    assert main(["collect", "--out", str(out), "--episodes", "1", "--episode-steps", "220", "--no-progress", "--force"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and ": 1 episodes, " in lines[0] and lines[0].endswith(str(out)), lines  # only the bar goes
    with PlainProgress(25) as bar:  # a line every ~10 % of the episodes, and at the end
        for _ in range(25):
            bar.update(bar.add_task("collecting", total=25), advance=1, description="collecting")
    done = [line.split(": ")[1].split(" ")[0] for line in capsys.readouterr().out.splitlines()]
    assert done == [f"{n}/25" for n in (3, 6, 9, 12, 15, 18, 21, 24, 25)]


def test_a_later_collect_removes_the_temp_folders_of_dead_collections_only(tmp_path, minari_root, capsys):
    import subprocess
    import sys

    from sb3_helios.cli import main

    out = tmp_path / "d"
    dead = tmp_path / ".d.tmp-999999999-0badc0de"  # a collection killed with SIGKILL: its pid is gone
    (dead / "helios" / "d-v0" / "data").mkdir(parents=True)
    other = tmp_path / ".e.tmp-999999999-0badc0de"  # another dataset's
    other.mkdir()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    live = tmp_path / f".d.tmp-{sleeper.pid}-0123abcd"  # a collection at work
    live.mkdir()
    try:
        assert main(["collect", "--out", str(out), "--episodes", "1", "--episode-steps", "220", "--no-progress"]) == 0
    finally:
        sleeper.kill()
        sleeper.wait()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"warning: removed {dead}, ") and "process 999999999" in err[0], err
    assert not dead.exists() and live.is_dir() and other.is_dir()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".d.")) == [live.name]  # its own is gone too


def test_collect_refuses_an_unwritable_or_file_blocked_out_at_once(tmp_path, minari_root):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(HeliosError, match=r"lies under .*afile'.*which is a file"):
        collect_dataset(str(tmp_path / "afile" / "sub"), episodes=1, progress=False)
    with pytest.raises(HeliosError, match="cannot be written"):
        collect_dataset("/proc/sb3_helios_x", episodes=1, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]
