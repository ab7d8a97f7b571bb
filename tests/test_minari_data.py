"""Minari loading, validation, the episode split and skill windows (sb3_helios.data.minari_data)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import minari_env

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.minari_data import Episodes, SkillWindows, load_episodes, split_episodes


def _tagged_episodes(lengths: list[int], obs_dim: int = 3, action_dim: int = 2) -> Episodes:
    """Episodes whose states say (episode, step) and whose actions say (episode, step) too."""
    observations, actions = [], []
    for e, steps in enumerate(lengths):
        obs = np.zeros((steps + 1, obs_dim), np.float32)
        obs[:, 0], obs[:, 1] = e, np.arange(steps + 1)
        act = np.zeros((steps, action_dim), np.float32)
        act[:, 0], act[:, 1] = e, np.arange(steps)
        observations.append(obs)
        actions.append(act)
    return Episodes(observations, actions, list(range(len(lengths))), "tagged")


def _check_windows(states: torch.Tensor, actions: torch.Tensor, horizon: int) -> None:
    assert states.shape[1:] == (horizon + 1, 3) and actions.shape[1:] == (horizon, 2)
    episode = states[:, :, 0]
    assert (episode == episode[:, :1]).all(), "a window crosses an episode boundary"
    assert (actions[:, :, 0] == episode[:, :1]).all()
    steps = states[:, :, 1]
    assert (steps[:, 1:] - steps[:, :-1] == 1).all(), "states of a window are not consecutive"
    assert (actions[:, :, 1] == steps[:, :-1]).all(), "a_t does not follow s_t"


def test_kitchen_dataset_loads_by_id_and_path(kitchen_dataset):
    with minari_env(kitchen_dataset.root):
        by_id = load_episodes(kitchen_dataset.dataset_id)
    by_dir = load_episodes(kitchen_dataset.path)
    by_data = load_episodes(kitchen_dataset.path / "data")
    assert len(by_id) == 4 and by_id.dataset_id == "tests/kitchen-random-v0"
    assert by_id.obs_dim == 59 and by_id.action_dim == 9
    assert [len(a) for a in by_id.actions] == [24, 30, 18, 26]
    assert by_id.observations[0].shape == (25, 59) and by_id.observations[0].dtype == np.float32
    for other in (by_dir, by_data):
        for a, b in zip(by_id.observations, other.observations):
            np.testing.assert_array_equal(a, b)


def test_windows_shapes_and_single_episode():
    lengths = [10, 57, 200, 15]
    windows = SkillWindows(_tagged_episodes(lengths), horizon=10)
    assert len(windows) == sum(n - 10 + 1 for n in lengths)
    all_states, all_actions = windows.windows(torch.arange(len(windows)))
    _check_windows(all_states, all_actions, 10)
    # every (episode, start) exactly once
    pairs = {(int(s[0, 0]), int(s[0, 1])) for s in all_states}
    assert len(pairs) == len(windows)
    states, actions = windows[len(windows) - 1]
    assert states[0, 0] == 3 and states[-1, 1] == 15 and actions[-1, 1] == 14

    gen = torch.Generator().manual_seed(0)
    states, actions = windows.sample(4000, gen)
    _check_windows(states, actions, 10)
    # reference sampling: an episode uniformly (not weighted by length), then a start
    counts = np.bincount(states[:, 0, 0].long().numpy(), minlength=4) / 4000
    np.testing.assert_allclose(counts, 0.25, atol=0.04)
    starts = states[states[:, 0, 0] == 2][:, 0, 1]
    assert starts.min() >= 0 and starts.max() <= 190 and len(starts.unique()) > 100


def test_window_sampling_is_seeded():
    windows = SkillWindows(_tagged_episodes([30, 40]), horizon=5)
    a = windows.sample(64, torch.Generator().manual_seed(3))[0]
    b = windows.sample(64, torch.Generator().manual_seed(3))[0]
    c = windows.sample(64, torch.Generator().manual_seed(4))[0]
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_split_by_episode():
    episodes = _tagged_episodes([20] * 250)
    train, val = split_episodes(episodes, 0.01, seed=0)
    assert len(train) + len(val) == 250 and len(val) == 2
    assert set(train.episode_ids).isdisjoint(val.episode_ids)
    assert sorted(train.episode_ids + val.episode_ids) == list(range(250))
    # a held-out episode's states are not among the training states
    assert all(int(o[0, 0]) in val.episode_ids for o in val.observations)
    assert split_episodes(episodes, 0.01, seed=0)[1].episode_ids == val.episode_ids
    small_train, small_val = split_episodes(_tagged_episodes([20, 20]), 0.01)
    assert len(small_train) == 1 and len(small_val) == 1
    single_train, single_val = split_episodes(_tagged_episodes([20]), 0.01)
    assert len(single_train) == 1 and len(single_val) == 0


def test_obs_stats():
    episodes = _tagged_episodes([4, 6])
    mean, std = episodes.obs_stats()
    stacked = np.concatenate(episodes.observations)
    np.testing.assert_allclose(mean, stacked.mean(0), rtol=1e-6)
    np.testing.assert_allclose(std, stacked.std(0), rtol=1e-5)


def _flat_episode(steps: int, obs_dim: int = 3, action_dim: int = 2, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(steps + 1, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, (steps, action_dim)).astype(np.float32),
    )


def test_short_episodes_are_skipped_with_a_warning(make_minari_dataset):
    ds = make_minari_dataset("tests/short-v0", [_flat_episode(4), _flat_episode(12), _flat_episode(9)])
    with pytest.warns(UserWarning, match=r"skipped 2 episode\(s\).*shorter than 10"):
        episodes = load_episodes(ds.path, min_length=10)
    assert episodes.episode_ids == [1] and episodes.info["skipped_episodes"] == [0, 2]


def test_bad_inputs_raise_one_line_errors(make_minari_dataset, tmp_path, monkeypatch):
    def one_line(exc_info) -> str:
        msg = str(exc_info.value)
        assert "\n" not in msg
        return msg

    short = make_minari_dataset("tests/tooshort-v0", [_flat_episode(3), _flat_episode(5)])
    with pytest.warns(UserWarning), pytest.raises(HeliosError) as exc:
        load_episodes(short.path, min_length=10)
    assert "no episode" in one_line(exc)

    obs, act = _flat_episode(12)
    obs[4, 1] = np.nan
    nan_ds = make_minari_dataset("tests/nan-v0", [_flat_episode(12), (obs, act)])
    with pytest.raises(HeliosError, match="episode 1 .*NaN/inf observations") as exc:
        load_episodes(nan_ds.path)
    one_line(exc)

    good = make_minari_dataset("tests/good-v0", [_flat_episode(12)])
    with pytest.raises(HeliosError, match="3-D observations but the config expects data.obs_dim=59"):
        load_episodes(good.path, obs_dim=59)
    with pytest.raises(HeliosError, match="2-D actions but the config expects data.action_dim=9"):
        load_episodes(good.path, action_dim=9)

    (tmp_path / "empty").mkdir()
    with pytest.raises(HeliosError, match="is not a Minari dataset") as exc:
        load_episodes(tmp_path / "empty")
    one_line(exc)

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "nowhere"))
    with pytest.raises(HeliosError, match="helios-sb3 collect") as exc:
        load_episodes("helios/missing-v0")
    one_line(exc)


def test_dict_observations_need_the_key(kitchen_dataset):
    with pytest.raises(HeliosError, match="without key 'state'.*data.obs_key"):
        load_episodes(kitchen_dataset.path, obs_key="state")


def test_several_datasets_load_as_one(tmp_path, monkeypatch):
    """Play data plus demonstrations of another task: minari.combine_datasets refuses the pair (their
    env specs differ), load_episodes concatenates them in order."""
    import minari

    from sb3_helios.data.kitchen_collect import PlayConfig, collect_dataset
    from sb3_helios.data.minari_io import load_collected

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    known, new = tmp_path / "known", tmp_path / "new"
    collect_dataset(known, episodes=2, seed=0, progress=False, config=PlayConfig(tasks=("light switch",), episode_steps=60))
    collect_dataset(new, episodes=1, seed=1, progress=False, config=PlayConfig(tasks=("slide cabinet",), episode_steps=80))
    with pytest.raises(ValueError, match="env_spec"):
        minari.combine_datasets([load_collected(known), load_collected(new)], "tests/combined-v0")
    a, b = load_episodes(known), load_episodes(new)
    both = load_episodes([known, str(new)])
    assert len(both) == 3 and both.n_steps == a.n_steps + b.n_steps
    for got, want in zip(both.observations + both.actions, a.observations + b.observations + a.actions + b.actions):
        np.testing.assert_array_equal(got, want)
    assert both.dataset_id == f"{a.dataset_id} + {b.dataset_id}"
    assert both.info["episodes_per_dataset"] == [2, 1]
    one = load_episodes([new])  # a list of one is that dataset
    assert one.dataset_id == b.dataset_id and one.n_steps == b.n_steps


def test_several_datasets_must_agree_in_size(make_minari_dataset):
    from conftest import synthetic_episodes

    six = make_minari_dataset("tests/six-v0", synthetic_episodes(2, 20))
    three = make_minari_dataset("tests/three-v0", [(obs[:, :3], act) for obs, act in synthetic_episodes(2, 20)])
    with pytest.raises(HeliosError, match="tests/three-v0.*3-D observations.*pass datasets of one environment"):
        load_episodes([six.path, three.path])
    with pytest.raises(HeliosError, match="empty list"):
        load_episodes([])


def test_dataset_records(tmp_path, monkeypatch):
    """What args.yml, checkpoints and bench.yml record: ids as given, directories absolute, a list of one as that one."""
    from sb3_helios.data.minari_data import dataset_arg, dataset_record

    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "data").mkdir()
    assert dataset_record("helios/kitchen-scripted-v2") == "helios/kitchen-scripted-v2"
    assert dataset_record(tmp_path / "data") == str((tmp_path / "data").resolve())
    assert dataset_record("~/data") == str((tmp_path / "data").resolve())  # older args.yml kept "~/data" as is
    assert dataset_record(["~/data"]) == dataset_record("~/data")
    assert dataset_record(["a/b-v0", "~/data"]) == ["a/b-v0", str((tmp_path / "data").resolve())]
    assert dataset_arg(["a/b-v0"]) == "a/b-v0" and dataset_arg(["a/b-v0", "c/d-v0"]) == ["a/b-v0", "c/d-v0"]
    assert dataset_arg(None) is None and dataset_arg("a/b-v0") == "a/b-v0"
