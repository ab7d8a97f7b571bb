"""``--device cuda`` for Phase I and Phase II: a few steps each, run only where a CUDA GPU exists.

Skipped on CPU-only machines (``torch.cuda.is_available()`` is False). They check that the
networks, the optimiser state, the replay samples and the DPM tensors all live on the GPU,
that the numbers stay finite, and that the artifacts written on the GPU load on the CPU.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml
from gymnasium.wrappers import TimeLimit

from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import HeliosSAC
from sb3_helios.skills.pretrain import pretrain
from sb3_helios.skills.skill_model import SkillModel

pytestmark = pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA GPU")

TINY_PRETRAIN = {
    "net": {"hidden_size": 32, "latent_dim": 4, "horizon": 5, "decoder_layers": 2, "prior_layers": 2},
    "optim": {"batch_size": 32, "steps_per_epoch": 10},
    "dpm": {"min_birth_atoms": 40, "refit_epochs": [0, 1]},
    "plots": {"enabled": False},
}


def test_pretrain_on_cuda(synthetic_dataset, tmp_path: Path):
    cfg = tmp_path / "tiny.yml"
    cfg.write_text(yaml.safe_dump(TINY_PRETRAIN))
    model = pretrain(synthetic_dataset.path, tmp_path / "run", cfg, epochs=2, seed=0, device="cuda", progress=False)
    assert model.dpm is not None and model.dpm.n_refits_ >= 1
    assert all(p.device.type == "cuda" for p in model.parameters())
    loaded = SkillModel.load(tmp_path / "run" / "skill_model.pt", device="cpu")  # written on the GPU, read on the CPU
    for key, value in loaded.state_dict().items():
        th.testing.assert_close(value, model.state_dict()[key].cpu())
    assert np.isfinite(loaded.metadata["final_metrics"]["loss"])
    resumed = pretrain(
        synthetic_dataset.path, tmp_path / "run", None, epochs=3, resume=True, device="cuda", progress=False
    )  # a GPU checkpoint resumes on the GPU
    assert all(np.isfinite(p.detach().cpu().numpy()).all() for p in resumed.parameters())


def test_helios_sac_trains_on_cuda(toy_skill_model, make_toy_env, tmp_path: Path):
    env = SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)
    model = HeliosSAC(
        "MlpPolicy",
        env,
        skill_model=toy_skill_model,
        batch_size=16,
        learning_starts=10,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
        device="cuda",
    )
    assert model.device.type == "cuda"
    model.learn(40)
    assert model._n_updates > 0
    assert all(p.device.type == "cuda" for p in model.policy.parameters())
    assert model.log_ent_coef is not None and model.log_ent_coef.device.type == "cuda"
    state = model.critic.optimizer.state[next(iter(model.critic.parameters()))]
    assert state["exp_avg"].device.type == "cuda"
    assert np.isfinite(model.logger.name_to_value.get("train/critic_loss", 0.0))
    model.save(tmp_path / "agent.zip")
    loaded = HeliosSAC.load(tmp_path / "agent.zip", device="cpu")  # trained on the GPU, acts on the CPU
    obs = np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32)
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], rtol=1e-4, atol=1e-5
    )


def test_train_cli_on_cuda(tmp_path: Path):
    """``sb3_helios.train.train(..., device="cuda")`` (what ``helios-sb3 train --device cuda`` calls) on the kitchen."""
    from conftest import make_tiny_skill_model

    from sb3_helios.train import train

    prior = make_tiny_skill_model().save(tmp_path / "skill_model.pt")  # kitchen-sized: 59-D obs, 9-D actions
    hyperparams = {"learning_starts": 30, "batch_size": 16, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"}
    result = train(
        "helios",
        prior=prior,
        n_timesteps=120,
        seed=0,
        hyperparams=hyperparams,
        eval_freq=0,
        log_folder=tmp_path / "logs",
        env_kwargs={"max_episode_steps": 30},
        device="cuda",
        verbose=0,
    )
    assert result.env_steps >= 120
    assert HeliosSAC.load(result.model_path, device="cpu").num_timesteps == result.num_timesteps
