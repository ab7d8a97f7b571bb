"""Scripted kitchen play data: the skills, the Minari dataset they produce, replay, bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.collect import (
    DATASET_PROFILES,
    DEFAULT_DATASET_ID,
    DEFAULT_EPISODE_STEPS,
    PLAY_PROFILES,
    PlayConfig,
    collect_dataset,
    ensure_default_dataset,
    episode_seed,
    is_dataset_id,
    load_collected,
    make_play_env,
    play_config,
    play_episode,
    profile_for,
    resolve_output,
)
from sb3_helios.data.kitchen_controller import CartesianController
from sb3_helios.data.kitchen_skills import DEFAULT_PACE, PACES, SKILL_STEP_BUDGET, get_pace, make_skill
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
    assert set(DATASET_PROFILES.values()) <= set(PLAY_PROFILES) and set(PLAY_PROFILES) <= set(PACES)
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
