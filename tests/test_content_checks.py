"""Damage caught by content: torch artifacts by their zip CRCs, collected datasets by the sha256 recorded
at collect time, any dataset by what it holds (finite, of its spaces' sizes, of sane magnitude, actions
inside their space). Each damage is a few bytes overwritten in the middle of a real file.

Real files throughout: tiny artifacts, the Minari fixtures of conftest and one tiny collected dataset.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import struct
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import make_tiny_skill_model, minari_env

from sb3_helios.baselines import FlatActionPrior
from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.data.minari_data import CHECKSUM_NAME, load_episodes
from sb3_helios.skills.skill_model import SkillModel

ENV = "FrankaKitchen-v1"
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
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny dataset written by ``collect_dataset`` (one 60-step episode of the light switch), with its checksums."""
    from sb3_helios.data.kitchen_collect import PlayConfig, collect_dataset

    root = tmp_path_factory.mktemp("collected")
    with minari_env(root / "minari"):
        collect_dataset(root / "ds", episodes=1, progress=False, config=PlayConfig(tasks=("light switch",), episode_steps=60))
    return root / "ds"


def overwrite_middle(path: Path, count: int = 8) -> None:
    """Flip ``count`` bytes in the middle of ``path`` (a bad sector, a faulty copy)."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def overwrite_value(h5: Path, name: str, value: float) -> None:
    """Overwrite the 8 bytes in the middle of the HDF5 dataset ``name``'s first chunk with the float64 ``value``."""
    import h5py

    with h5py.File(h5, "r") as file:
        data = file[name]
        assert data.dtype == np.float64 and data.compression is None
        chunk = data.id.get_chunk_info(0)
    with open(h5, "r+b") as handle:
        handle.seek(chunk.byte_offset + chunk.size // 16 * 8)
        handle.write(struct.pack("<d", value))


def copy_dataset(source: Path, target: Path, checksums: bool = True) -> Path:
    """A copy of a dataset directory; without its checksums it stands for a dataset we did not write (D4RL)."""
    shutil.copytree(source, target)
    if not checksums:
        (target / CHECKSUM_NAME).unlink()
    return target


def one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str], expected: str) -> str:
    """Run the CLI: exit 2 and one ``error:`` line on stderr matching the regex ``expected``; returns the line."""
    capsys.readouterr()
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert re.search(expected, err[0]), err[0]
    return err[0]


def train_args(algo: str, logs: Path, *extra: str) -> list[str]:
    return ["train", "--algo", algo, "-n", "90", "-f", str(logs), "--seed", "0", "--verbose", "0", "--eval-freq", "0",
            "--env-kwargs", "max_episode_steps:30", "-params", *TINY, *extra]  # fmt: skip


# --------------------------------------------------------------------------- torch files: their zip CRCs
@pytest.mark.parametrize("kind", ["skill_model", "flat_prior"])
def test_a_torch_artifact_with_overwritten_bytes_is_refused(tmp_path: Path, kind: str) -> None:
    if kind == "skill_model":
        path, load, fix = make_tiny_skill_model().save(tmp_path / "skill_model.pt"), SkillModel.load, "`helios-sb3 pretrain`"
    else:
        torch.manual_seed(0)
        path = FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(tmp_path / "flat_prior.pt")
        load, fix = FlatActionPrior.load, "`helios-sb3 pretrain --config flat_prior`"
    load(path)  # intact: loads
    overwrite_middle(path)
    assert zipfile.ZipFile(path).testzip() is not None  # a member's data was hit: torch.load alone would take it
    with pytest.raises(HeliosError, match=r"is damaged \(member '.*' fails its CRC check\)") as exc:
        load(path)
    message = str(exc.value)
    assert "\n" not in message and str(path) in message and fix in message
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(HeliosError, match=r"is damaged \(BadZipFile"):
        load(path)


def test_train_refuses_a_damaged_prior_before_its_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prior = make_tiny_skill_model().save(tmp_path / "skill_model.pt")
    torch.manual_seed(0)
    flat = FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(tmp_path / "flat_prior.pt")
    for path in (prior, flat):
        overwrite_middle(path)
    logs = tmp_path / "logs"
    one_line_error(train_args("helios", logs, "--prior", str(prior)), capsys, r"skill model .*skill_model\.pt' is damaged")
    one_line_error(train_args("flat_prior", logs, "--prior", str(flat)), capsys, r"flat prior .*flat_prior\.pt' is damaged")
    assert not logs.exists()


def test_pretrain_resume_refuses_a_checkpoint_with_overwritten_bytes(
    tmp_path: Path, synthetic_dataset, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_helios.skills.pretrain import pretrain

    config = tmp_path / "tiny.yml"
    config.write_text(TINY_PRETRAIN)
    out = tmp_path / "p"
    assert main(["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(out), "--config", str(config),
                 "--no-progress"]) == 0  # fmt: skip
    overwrite_middle(out / "checkpoint.pt")
    metrics = (out / "metrics.csv").read_text()
    expected = r"checkpoint '.*checkpoint\.pt' is damaged \(member '.*' fails its CRC check\).*--force to start over"
    one_line_error(["pretrain", "--out", str(out), "--resume", "--epochs", "2", "--no-progress"], capsys, expected)
    with pytest.raises(HeliosError, match=expected):  # the library call, with its dataset given
        pretrain(synthetic_dataset.path, out, resume=True, epochs=2, progress=False)
    assert (out / "metrics.csv").read_text() == metrics  # nothing was trained on from it


def test_resume_passes_over_a_checkpoint_with_overwritten_bytes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_helios.helios_sac import HeliosSAC
    from sb3_helios.training.zips import zip_problem

    prior = make_tiny_skill_model().save(tmp_path / "skill_model.pt")
    assert main(train_args("helios", tmp_path, "--prior", str(prior), "--save-freq", "30")) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    (run / f"{ENV}.zip").unlink()  # a crash after the last checkpoint ...
    newest = run / "rl_model_30_steps.zip"
    overwrite_middle(newest)  # ... whose file has a few bad bytes
    assert zip_problem(newest) is not None
    capsys.readouterr()
    assert main(["train", "--algo", "helios", "-f", str(tmp_path), "--resume", "--verbose", "0"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "skipping damaged snapshot" in err[0] and "rl_model_30_steps.zip" in err[0], err
    assert "resuming from rl_model_20_steps.zip" in err[0]
    assert HeliosSAC.load(run / f"{ENV}.zip", device="cpu").num_timesteps == 30


# --------------------------------------------------------------------------- collected datasets: their sha256
def test_collect_records_the_sha256_of_its_files(collected: Path, synthetic_dataset) -> None:
    lines = (collected / CHECKSUM_NAME).read_text().splitlines()
    assert [line.split("  ", 1)[1] for line in lines] == ["data/main_data.hdf5", "data/metadata.json"]
    for line in lines:
        digest, name = line.split("  ", 1)
        assert digest == hashlib.sha256((collected / name).read_bytes()).hexdigest()
    first = load_episodes(collected)
    assert len(load_episodes(collected / "data")) == len(first) == 1  # a load changes none of the files
    assert not (synthetic_dataset.path / CHECKSUM_NAME).exists()
    assert len(load_episodes(synthetic_dataset.path)) == 12  # a dataset without a record loads as before


def test_a_collected_dataset_with_overwritten_bytes_is_refused(collected: Path, tmp_path: Path) -> None:
    data = copy_dataset(collected, tmp_path / "ds") / "data"
    overwrite_middle(data / "main_data.hdf5")
    with pytest.raises(HeliosError, match=r"main_data\.hdf5' does not match the sha256 recorded") as exc:
        load_episodes(data.parent)
    assert "\n" not in str(exc.value) and "helios-sb3 collect --force" in str(exc.value)
    shutil.copy(collected / "data" / "main_data.hdf5", data / "main_data.hdf5")
    metadata = json.loads((data / "metadata.json").read_text())
    (data / "metadata.json").write_text(json.dumps({**metadata, "author": "someone else"}))
    with pytest.raises(HeliosError, match=r"metadata\.json' does not match the sha256 recorded"):
        load_episodes(data)
    shutil.copy(collected / "data" / "metadata.json", data / "metadata.json")
    with open(data.parent / CHECKSUM_NAME, "a") as record:
        record.write(f"{'0' * 64}  data/episode_index.bin\n")
    with pytest.raises(HeliosError, match=r"episode_index\.bin', listed in checksums\.sha256, is missing"):
        load_episodes(data)


def test_pretrain_and_bc_refuse_damaged_data_before_any_folder(
    collected: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    damaged = copy_dataset(collected, tmp_path / "damaged")
    overwrite_middle(damaged / "data" / "main_data.hdf5")
    truncated = copy_dataset(collected, tmp_path / "truncated", checksums=False)  # no record: the HDF5 read fails
    h5 = truncated / "data" / "main_data.hdf5"
    h5.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    for dataset, expected in ((damaged, "does not match the sha256"), (truncated, "cannot be read .*truncated")):
        pretrain = ["pretrain", "--dataset", str(dataset), "--no-progress"]
        one_line_error([*pretrain, "--out", str(tmp_path / "p")], capsys, expected)
        one_line_error([*pretrain, "--out", str(tmp_path / "f"), "--config", "flat_prior"], capsys, expected)
        one_line_error(train_args("bc", tmp_path / "logs", "--dataset", str(dataset)), capsys, expected)
    assert not any((tmp_path / name).exists() for name in ("p", "f", "logs"))


# --------------------------------------------------------------------------- any dataset: what it holds
def test_an_observation_of_absurd_magnitude_is_refused(collected: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    dataset = copy_dataset(collected, tmp_path / "ds", checksums=False)  # nothing recorded to compare with
    overwrite_value(dataset / "data" / "main_data.hdf5", "episode_0/observations/observation", 2.5e29)
    expected = r"episode 0 of 'helios/ds-v0' has observations of 2\.5e\+29 in magnitude at step \d+ \(more than 1e\+06\)"
    with pytest.raises(HeliosError, match=expected) as exc:
        load_episodes(dataset)
    assert "\n" not in str(exc.value) and "recreate it" in str(exc.value)
    one_line_error(train_args("bc", tmp_path / "logs", "--dataset", str(dataset)), capsys, expected)
    assert not (tmp_path / "logs").exists()


def _episode(steps: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(steps + 1, 3)).astype(np.float32), rng.uniform(-1, 1, (steps, 2)).astype(np.float32)


def test_actions_outside_their_space_are_named_in_a_warning(make_minari_dataset) -> None:
    obs, act = _episode()
    act[4, 1] = 1.5
    outside = make_minari_dataset("tests/outside-v0", [_episode(), (obs, act)])
    with pytest.warns(UserWarning, match=r"episode 1 of 'tests/outside-v0' has action 1\.5 at step 4 \(dimension 1\) "
                                         r"outside its action space's \[-1, 1\] \(1 value\(s\)\); the env clips"):  # fmt: skip
        assert len(load_episodes(outside.path)) == 2
    act[4, 1] = 1.0 + 1e-4  # rounding: within the slack
    assert len(load_episodes(make_minari_dataset("tests/rounded-v0", [(obs, act)]).path)) == 1
    act[4, 1] = 3e7  # an unbounded action space: only the magnitude
    unbounded = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    loud = make_minari_dataset("tests/unbounded-v0", [(obs, act)], action_space=unbounded)
    with pytest.raises(HeliosError, match=r"episode 0 of 'tests/unbounded-v0' has actions of 3e\+07 in magnitude at step 4"):
        load_episodes(loud.path)


def test_sizes_other_than_the_spaces_are_refused(make_minari_dataset) -> None:
    obs, act = _episode()
    six = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    narrow = make_minari_dataset("tests/narrow-v0", [(obs, act)], observation_space=six,
                                 action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32))  # fmt: skip
    with pytest.raises(HeliosError, match=r"episode 0 of 'tests/narrow-v0' has 3-D observations but its space has 6"):
        load_episodes(narrow.path)
