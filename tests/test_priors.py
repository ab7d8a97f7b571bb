"""Shipped priors: usable by name in train, bench and the zoo plugin, recorded by name, a local file wins."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
import yaml

from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.priors import SHIPPED_PRIORS, prior_record, resolve_prior
from sb3_helios.skills.skill_model import SkillModel

ENV = "FrankaKitchen-v1"
TINY = ["learning_starts:20", "batch_size:8", "buffer_size:500", "policy_kwargs:dict(net_arch=[16])"]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize("name", list(SHIPPED_PRIORS))
def test_shipped_priors_load_by_name_and_match_their_record(name: str) -> None:
    shipped = SHIPPED_PRIORS[name]
    assert resolve_prior(name) == shipped.path and shipped.path.stat().st_size < 2_000_000
    model = SkillModel.load(name)
    assert (model.obs_dim, model.action_dim, model.horizon) == (59, 9, 10)
    assert model.metadata["dataset_id"] == shipped.dataset_id and model.metadata["epochs"] == shipped.epochs
    assert (model.dpm is not None) == (shipped.method == "helios")  # helios carries its DPM, spirl none


def test_a_local_file_of_the_same_name_wins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "kitchen-helios").write_text("not a model")
    assert resolve_prior("kitchen-helios") == Path("kitchen-helios")
    assert prior_record("kitchen-helios") == str(tmp_path / "kitchen-helios")
    with pytest.raises(HeliosError, match="not a readable skill model"):
        SkillModel.load("kitchen-helios")
    os.remove("kitchen-helios")
    assert prior_record("kitchen-helios") == "kitchen-helios"


def test_a_misspelt_name_lists_the_shipped_ones() -> None:
    with pytest.raises(HeliosError, match="kitchen-helios, kitchen-spirl"):
        SkillModel.load("kitchen-helio")


def test_train_takes_a_shipped_prior_and_records_its_name(tmp_path: Path) -> None:
    args = ["train", "--algo", "spirl", "--prior", "kitchen-spirl", "-n", "60", "-f", str(tmp_path), "--seed", "0",
            "--verbose", "0", "--eval-freq", "0", "--env-kwargs", "max_episode_steps:30", "-params", *TINY]  # fmt: skip
    assert main(args) == 0
    run = tmp_path / "spirl" / f"{ENV}_1"
    assert yaml.safe_load((run / ENV / "args.yml").read_text())["prior"] == "kitchen-spirl"
    # A resume names the same prior by the same name: it matches the run's record.
    assert main(["train", "--algo", "spirl", "--prior", "kitchen-spirl", "-f", str(tmp_path), "--resume", "-n", "80",
                 "--verbose", "0"]) == 0  # fmt: skip
    assert main(["train", "--algo", "spirl", "--prior", "kitchen-helios", "-f", str(tmp_path), "--resume", "-n", "90",
                 "--verbose", "0"]) == 2  # fmt: skip


def test_bench_and_the_zoo_take_shipped_names() -> None:
    from sb3_helios.benchmark.settings import _given_priors, check_given_prior
    from sb3_helios.zoo import make_skill_env

    assert _given_priors({"helios": "kitchen-helios", "spirl": "kitchen-spirl"}) == {
        "helios": "kitchen-helios",
        "spirl": "kitchen-spirl",
    }
    check_given_prior("helios", "kitchen-helios")
    with pytest.raises(HeliosError, match="without a DPM"):
        check_given_prior("helios", "kitchen-spirl")
    env = make_skill_env(prior="kitchen-helios")
    try:
        assert env.action_space.shape == (10,)
    finally:
        env.close()
