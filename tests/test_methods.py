"""The method registry: the built-in specs, the method name saved in zips, and a toy method added as one entry + one YAML."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
import yaml

from sb3_helios.common.errors import HeliosError
from sb3_helios.methods import METHOD_ATTR, METHODS, MethodSpec, get_method, register_method, unregister_method

ENV = "FrankaKitchen-v1"
EPISODE = 20
#: The whole toy method's config: a tmp zoo YAML, as `-conf` passes one.
TOY_YAML = {ENV: {"n_timesteps": 40, "policy": "MlpPolicy", "learning_starts": 20, "batch_size": 8, "buffer_size": 500,
                  "train_freq": 1, "gradient_steps": 1, "policy_kwargs": "dict(net_arch=[16])"}}  # fmt: skip


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture
def toy_method() -> Iterator[MethodSpec]:
    """SB3's TD3 on raw kitchen actions: a baseline the code base has never heard of."""
    spec = register_method(MethodSpec("toy_td3", "stable_baselines3:TD3", "flat", "toy_td3", label="TD3 (toy)"))
    yield spec
    unregister_method("toy_td3")


def test_builtin_specs() -> None:
    from stable_baselines3 import SAC

    from sb3_helios.baselines import BC_KEYS, BCSAC, FlatPriorSAC
    from sb3_helios.helios_sac import HeliosSAC

    classes = {"helios": HeliosSAC, "spirl": HeliosSAC, "ssp": HeliosSAC, "flat_prior": FlatPriorSAC, "bc": BCSAC, "sac": SAC}
    assert list(METHODS)[:6] == list(classes)
    for name, cls in classes.items():
        assert get_method(name).algo_class() is cls
    assert [n for n in classes if METHODS[n].is_skill] == ["helios", "spirl", "ssp"]
    assert {n: METHODS[n].prior for n in classes} == {"helios": "helios", "spirl": "spirl", "ssp": "spirl",
                                                      "flat_prior": "flat_prior", "bc": None, "sac": None}  # fmt: skip
    assert METHODS["ssp"].model_kwargs["regularization"] == "entropy"
    assert METHODS["bc"].needs_dataset and METHODS["bc"].extra_keys == BC_KEYS
    with pytest.raises(HeliosError, match="unknown algo 'ppo'"):
        get_method("ppo")
    with pytest.raises(HeliosError, match="needs a skill prior"):
        register_method(MethodSpec("bad", "stable_baselines3:SAC", "skill", "helios"))
    assert [n for n in classes if METHODS[n].zoo] == ["helios", "spirl"]  # the rl_zoo3 plugin's algorithms
    with pytest.raises(HeliosError, match="only a skill method can be an rl_zoo3 algorithm"):
        register_method(MethodSpec("bad", "stable_baselines3:SAC", "flat", "sac", zoo=True))
    assert "bad" not in METHODS


def test_toy_method_is_one_entry_and_one_yaml(tmp_path: Path, toy_method: MethodSpec) -> None:
    from stable_baselines3 import TD3

    from sb3_helios.evaluate import evaluate_model, load_for_evaluation
    from sb3_helios.train import detect_algo_family, method_of_zip, train, valid_hyperparam_keys

    conf = tmp_path / "toy_td3.yml"
    conf.write_text(yaml.safe_dump(TOY_YAML))
    # TD3's own arguments are config keys, SAC's entropy ones are not.
    assert "policy_delay" in valid_hyperparam_keys("toy_td3") and "ent_coef" not in valid_hyperparam_keys("toy_td3")
    result = train("toy_td3", config_file=conf, seed=0, log_folder=tmp_path / "logs", eval_freq=20, eval_episodes=1,
                   env_kwargs={"max_episode_steps": EPISODE}, verbose=0)  # fmt: skip
    assert result.save_path == tmp_path / "logs" / "toy_td3" / f"{ENV}_1"
    assert result.num_timesteps == 40 and result.horizon == 1
    model = TD3.load(result.model_path, device="cpu")  # a plain SB3 zip
    assert model.num_timesteps == 40 and model.actor.mu[0].out_features == 16
    # The method is saved in the zip and read back, not guessed (a TD3 policy matches no built-in family).
    assert method_of_zip(result.model_path) == "toy_td3" == getattr(model, METHOD_ATTR)
    assert detect_algo_family(result.model_path) == "toy_td3"
    loaded, family = load_for_evaluation(result.model_path)
    assert isinstance(loaded, TD3) and family == "toy_td3"
    report = evaluate_model(result.model_path, episodes=1, env_kwargs={"max_episode_steps": EPISODE}, plot=False)
    assert report.algo == "toy_td3" and report.episodes[0].env_steps == EPISODE
    # A key of another algorithm in its config is refused, as for the built-in methods.
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({ENV: {**TOY_YAML[ENV], "ent_coef": "auto"}}))
    with pytest.raises(HeliosError, match=r"unknown hyperparameter\(s\) \['ent_coef'\]"):
        train("toy_td3", config_file=bad, log_folder=tmp_path / "logs2", verbose=0)


def _strip_method(src: Path, dst: Path) -> None:
    """A copy of ``src`` without the saved method name: a zip from before the name was stored."""
    with zipfile.ZipFile(src) as old, zipfile.ZipFile(dst, "w") as new:
        for item in old.infolist():
            payload = old.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data.pop(METHOD_ATTR)
                payload = json.dumps(data).encode()
            new.writestr(item, payload)


def test_old_zips_fall_back_to_the_family_guess(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    from sb3_helios.evaluate import load_for_evaluation
    from sb3_helios.train import detect_algo_family, method_of_zip, train

    result = train("sac", n_timesteps=20, seed=0, log_folder=tmp_path, eval_freq=0, verbose=0,
                   hyperparams={"learning_starts": 10, "batch_size": 8, "buffer_size": 200, "policy_kwargs": "dict(net_arch=[8])"},
                   env_kwargs={"max_episode_steps": EPISODE})  # fmt: skip
    assert method_of_zip(result.model_path) == "sac"
    old = tmp_path / "old.zip"
    _strip_method(result.model_path, old)
    assert method_of_zip(old) is None and detect_algo_family(old) == "sac"
    model, family = load_for_evaluation(old)
    assert isinstance(model, SAC) and family == "sac" and getattr(model, METHOD_ATTR) == "sac"
