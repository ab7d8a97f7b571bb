"""Phase I: losses, config, and the pretraining loop end to end (sb3_helios.skills.pretrain)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from torch.distributions import Normal, kl_divergence

from sb3_helios.cli import main
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.machine import read_machine_records
from sb3_helios.skills.losses import HALF_LOG_2PI, LossConfig, kl_mixture, kl_prior, kl_standard_normal, skill_loss
from sb3_helios.skills.pretrain import (
    CONFIG_DIR,
    METRIC_COLUMNS,
    PretrainConfig,
    config_kind,
    load_config,
    pretrain,
)
from sb3_helios.skills.skill_model import SkillModel, gaussian_kl

torch.set_num_threads(1)

# A tiny network and short epochs: the loop, not the model, is under test.
TINY = {
    "net": {"hidden_size": 32, "latent_dim": 4, "horizon": 5, "decoder_layers": 2, "prior_layers": 2},
    "optim": {"batch_size": 32, "steps_per_epoch": 15},
    "dpm": {"min_birth_atoms": 40, "refit_epochs": [0, 1, 2, 3, 5]},
    "plots": {"enabled": False},
}


def _config(tmp_path: Path, extra: dict | None = None, name: str = "tiny.yml") -> Path:
    values = {k: dict(v) for k, v in TINY.items()}
    for section, entries in (extra or {}).items():
        values.setdefault(section, {}).update(entries)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(values))
    return path


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- losses
def test_gaussian_kl_matches_torch_distributions():
    gen = torch.Generator().manual_seed(0)
    mu_q, mu_p = torch.randn(5, 3, generator=gen), torch.randn(5, 3, generator=gen)
    ls_q, ls_p = 0.5 * torch.randn(5, 3, generator=gen), 0.5 * torch.randn(5, 3, generator=gen)
    expected = kl_divergence(Normal(mu_q, ls_q.exp()), Normal(mu_p, ls_p.exp()))
    torch.testing.assert_close(gaussian_kl(mu_q, ls_q, mu_p, ls_p), expected)
    standard = kl_divergence(Normal(mu_q, ls_q.exp()), Normal(0.0, 1.0))
    torch.testing.assert_close(kl_standard_normal(mu_q, ls_q, "sum"), standard.sum(-1).mean())
    torch.testing.assert_close(kl_standard_normal(mu_q, ls_q, "mean"), standard.mean())
    torch.testing.assert_close(kl_prior(mu_q, ls_q, mu_p, ls_p, "sum"), expected.sum(-1).mean())


def test_mixture_kl_is_the_responsibility_weighted_sum():
    gen = torch.Generator().manual_seed(1)
    batch, k, nz = 6, 3, 4
    mu = torch.randn(batch, nz, generator=gen, requires_grad=True)
    log_std = (0.3 * torch.randn(batch, nz, generator=gen)).requires_grad_()
    means = torch.randn(k, nz, generator=gen, requires_grad=True)
    variances = (torch.rand(k, nz, generator=gen) + 0.2).requires_grad_()
    resp = torch.softmax(torch.randn(batch, k, generator=gen), -1).requires_grad_()
    q = Normal(mu[:, None], log_std.exp()[:, None])
    p = Normal(means[None], variances.sqrt()[None])
    per_component = kl_divergence(q, p).sum(-1)  # (B, K)
    expected = (resp * per_component).sum(-1).mean()
    value = kl_mixture(mu, log_std, means, variances, resp, "sum")
    torch.testing.assert_close(value, expected)
    # one-hot responsibilities pick a single component's KL
    one_hot = torch.nn.functional.one_hot(torch.tensor([2] * batch), k).float()
    torch.testing.assert_close(kl_mixture(mu, log_std, means, variances, one_hot), per_component[:, 2].mean())
    # DPM parameters and responsibilities are constants: gradients reach the posterior only
    value.backward()
    assert mu.grad is not None and log_std.grad is not None and mu.grad.abs().sum() > 0
    assert means.grad is None and variances.grad is None and resp.grad is None


def test_skill_loss_terms_and_gradients():
    gen = torch.Generator().manual_seed(2)
    mu = torch.randn(8, 4, generator=gen, requires_grad=True)
    log_std = torch.zeros(8, 4, requires_grad=True)
    prior_mu = torch.zeros(8, 4, requires_grad=True)
    prior_log_std = torch.zeros(8, 4, requires_grad=True)
    recon, actions = torch.randn(8, 5, 2, generator=gen), torch.randn(8, 5, 2, generator=gen)
    cfg = LossConfig()
    loss = skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, cfg)
    # the reference's reconstruction term: the NLL of a unit-variance Gaussian, mean over entries
    unit_gaussian = torch.distributions.Normal(recon, torch.ones_like(recon))
    torch.testing.assert_close(loss.rec, -unit_gaussian.log_prob(actions).mean())
    mse = skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, LossConfig(rec_loss="mse"))
    torch.testing.assert_close(mse.rec, ((recon - actions) ** 2).mean())
    torch.testing.assert_close(loss.kl, kl_standard_normal(mu, log_std, "mean"))
    torch.testing.assert_close(loss.total, loss.rec + 5e-4 * loss.kl + loss.prior)
    # the prior KL trains the prior only: without the middle term, q gets no gradient
    no_kl = LossConfig(rec_weight=0.0, kl_weight=0.0)
    skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, no_kl).total.backward()
    assert mu.grad is None or mu.grad.abs().sum() == 0
    assert prior_mu.grad.abs().sum() > 0
    with pytest.raises(HeliosError, match="reduction"):
        LossConfig(dpm_kl_reduction="max")
    with pytest.raises(HeliosError, match="rec_loss must be one of"):
        LossConfig(rec_loss="l1")


# --------------------------------------------------------------------------- config
def test_config_defaults_schedule_and_packaged_files():
    defaults = PretrainConfig()
    assert defaults.optim.lr == 1e-3 and defaults.optim.batch_size == 128 and defaults.optim.epochs == 100
    assert defaults.loss.kl_weight == 5e-4 and defaults.net.latent_dim == 10 and defaults.net.horizon == 10
    fits = [e for e in range(100) if defaults.dpm.refits_after(e)]
    # the reference's schedule: the gap after a refit at epoch e is int(exp(4 e / 100))
    assert fits == list(range(19)) + [20, 22, 24, 26, 28, 31, 34, 37, 41, 46, 52, 60, 71, 88]
    assert defaults.loss.rec_loss == "nll" and load_config("kitchen").loss.rec_loss == "nll"
    # Phase I's DPM: a birth earns 0.1 nats per datum, merges only when the ELBO rises (the settling rules)
    from sb3_helios.skills.pretrain import _fit_dpm

    dpm_cfg = load_config("kitchen").dpm
    assert (dpm_cfg.component_margin, dpm_cfg.merge_margin) == (0.1, 0.0)
    fitted = _fit_dpm(None, np.random.default_rng(0).normal(size=(2000, 3)), dpm_cfg, seed=0)
    assert (fitted.component_margin, fitted.merge_margin) == (0.1, 0.0)
    former = load_config({"dpm": {"refit_schedule": "dense_then_every"}})
    assert [e for e in range(100) if former.dpm.refits_after(e)] == list(range(19)) + list(range(19, 100, 6))
    # one epoch: one pass over the steps; the reference's: 50 passes of a loader of steps / (L + 1) windows
    assert defaults.optim.gradient_steps_per_epoch(137_000, 10) == 137_000 // 128
    reference = load_config("kitchen_reference_epochs")
    assert reference.optim.epoch_cycles == 50 and reference.optim.gradient_steps_per_epoch(137_000, 10) == 4_864
    assert reference.to_dict() == load_config("kitchen", {"optim": {"epoch_cycles": 50}}).to_dict()
    with pytest.raises(HeliosError, match="epoch_cycles must be at least 1"):
        load_config({"optim": {"epoch_cycles": 0}})
    with pytest.raises(HeliosError, match="refit_schedule must be one of"):
        load_config({"dpm": {"refit_schedule": "sometimes"}})
    kitchen = yaml.safe_load((CONFIG_DIR / "kitchen.yml").read_text())
    assert (
        load_config("kitchen").to_dict()
        == PretrainConfig.from_dict(
            {"data": {"obs_dim": 59, "action_dim": 9}, "net": {"obs_features": "kitchen_positions"}}
        ).to_dict()
    )
    assert load_config("kitchen").net.obs_features == tuple(range(9)) + tuple(range(18, 39))
    assert kitchen["dpm"]["gamma0"] == 5.0
    spirl = load_config("spirl")
    assert not spirl.dpm.enabled and not any(spirl.dpm.refits_after(e) for e in range(100))
    # flat_prior is the flat baseline's single-step action prior p(a | s), not a skill model.
    assert config_kind("flat_prior") == "flat_action_prior"
    assert config_kind("kitchen") == config_kind("spirl") == config_kind(None) == "skill_model"
    flat = load_config("flat_prior")  # the sections pretrain_flat_prior reads, "kind" dropped
    assert (flat.net.hidden_size, flat.net.prior_layers, flat.data.obs_dim, flat.optim.epochs) == (128, 6, 59, 100)
    with pytest.raises(HeliosError, match="kind 'mixture' is unknown"):
        load_config({"kind": "mixture"})
    explicit = load_config({"dpm": {"refit_epochs": [3]}})
    assert [e for e in range(10) if explicit.dpm.refits_after(e)] == [3]
    assert load_config({"optim": {"lr": "1e-3"}}).optim.lr == 1e-3


def test_position_only_networks_ignore_velocities_and_round_trip(tmp_path):
    cfg = load_config(
        {"net": {"obs_features": "kitchen_positions", "hidden_size": 16, "decoder_layers": 1, "prior_layers": 1}}
    ).net
    model = SkillModel(59, 9, cfg).eval()
    assert model.decoder.net[0].in_features == 30 + cfg.latent_dim and model.prior.net[0].in_features == 30
    obs, z = torch.randn(8, 59), torch.randn(8, cfg.latent_dim)
    moved = obs.clone()
    moved[:, 9:18] += 3.0  # joint velocities
    moved[:, 39:] -= 3.0  # object velocities
    torch.testing.assert_close(model.decode(obs, z), model.decode(moved, z), rtol=0, atol=0)
    torch.testing.assert_close(model.prior_params(obs)[0], model.prior_params(moved)[0], rtol=0, atol=0)
    moved[:, 0] += 1.0  # a joint position does matter
    assert not torch.equal(model.decode(obs, z), model.decode(moved, z))
    loaded = SkillModel.load(model.save(tmp_path / "m.pt"))
    assert loaded.net_config.obs_features == cfg.obs_features
    torch.testing.assert_close(loaded.decode(obs, z), model.decode(obs, z), rtol=0, atol=0)


def test_obs_feature_errors_name_the_fix():
    with pytest.raises(HeliosError, match="unknown net.obs_features 'velocities'.*kitchen_positions"):
        load_config({"net": {"obs_features": "velocities"}})
    with pytest.raises(HeliosError, match="distinct indices"):
        load_config({"net": {"obs_features": [1, 1]}})
    with pytest.raises(HeliosError, match="selects index 70 but observations have 59 entries"):
        SkillModel(59, 9, load_config({"net": {"obs_features": [0, 70]}}).net)
    assert load_config({"net": {"obs_features": [3, 1]}}).net.obs_features == (3, 1)


def test_config_errors_name_the_valid_keys(tmp_path):
    with pytest.raises(HeliosError, match=r"unknown key\(s\) \['lr_rate'\].*valid keys: \[.*'lr'"):
        load_config({"optim": {"lr_rate": 1.0}})
    with pytest.raises(HeliosError, match=r"unknown pretrain config section\(s\) \['optimizer'\]"):
        load_config({"optimizer": {}})
    with pytest.raises(HeliosError, match=r"unknown key\(s\) \['width'\] in pretrain config section 'net'"):
        load_config({"net": {"width": 3}})
    with pytest.raises(HeliosError, match="optim.batch_size=.*wrong type"):
        load_config({"optim": {"batch_size": "big"}})
    with pytest.raises(
        HeliosError,
        match="not found; pass a YAML file or one of: flat_prior, kitchen, kitchen_reference_epochs, pointmaze, pointmaze_flat_prior, pointmaze_spirl, spirl",
    ):
        load_config(tmp_path / "missing.yml")


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("optim", "grad_clip_norm", -1.0, r"optim.grad_clip_norm must be > 0 \(or null"),  # torch would flip the gradient
        ("optim", "grad_clip_norm", 0.0, "optim.grad_clip_norm must be > 0"),
        ("optim", "lr", -1.0, "optim.lr must be > 0, not -1.0"),
        ("optim", "weight_decay", -0.1, "optim.weight_decay must be >= 0"),
        ("optim", "batch_size", 0, "optim.batch_size must be at least 1, not 0"),
        ("net", "hidden_size", 0, "net.hidden_size must be at least 1, not 0"),
        ("net", "latent_dim", 0, "net.latent_dim must be at least 1"),
        ("net", "encoder_cell", "lstmx", "net.encoder_cell must be one of gru, lstm, not 'lstmx'"),
        ("net", "log_std_bounds", [2.0, -10.0], "net.log_std_bounds must be .* low < high"),
    ],
)
def test_config_values_out_of_range_are_refused_by_name(section, key, value, message):
    with pytest.raises(HeliosError, match=message):
        load_config({section: {key: value}})
    load_config({"optim": {"grad_clip_norm": 1.0, "weight_decay": 0.0}, "net": {"decoder_layers": 0}})  # the bounds: fine


# --------------------------------------------------------------------------- the loop
def test_cli_end_to_end_on_kitchen_data(kitchen_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    cfg = _config(
        tmp_path,
        {
            "plots": {"enabled": True, "tsne_samples": 60},
            "dpm": {"samples": "windows"},
            "data": {"obs_dim": 59, "action_dim": 9},
        },
    )
    code = main(
        [
            "pretrain",
            "--dataset",
            str(kitchen_dataset.path),
            "--out",
            str(out),
            "--config",
            str(cfg),
            "--epochs",
            "2",
            "--seed",
            "1",
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert "skill_model.pt" in capsys.readouterr().out
    rows = _rows(out)
    assert len(rows) == 2 and list(rows[0]) == list(METRIC_COLUMNS)
    for name in ("epoch", "loss", "rec_loss", "kl_dpm", "kl_prior", "num_clusters", "val_rec_loss", "time_s"):
        assert rows[-1][name] != ""
    assert all(np.isfinite(float(r["loss"])) for r in rows) and rows[0]["dpm_refit"] == "1"
    for plot in ("loss.png", "num_clusters.png", "latent_tsne.png"):
        path = out / "plots" / plot
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000

    model = SkillModel.load(out / "skill_model.pt")
    assert model.obs_dim == 59 and model.action_dim == 9 and model.horizon == 5
    assert model.metadata["dataset_id"] == "tests/kitchen-random-v0" and model.metadata["epochs"] == 2
    assert model.metadata["num_clusters"] == model.n_components == int(rows[-1]["num_clusters"])
    assert model.dpm is not None
    # the artifact decodes exactly like the trained model in the last checkpoint
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    fresh = SkillModel.from_spec(model.to_spec())
    fresh.load_state_dict(ckpt["model"])
    fresh.eval()
    obs, z = torch.randn(7, 59), torch.randn(7, 4)
    torch.testing.assert_close(model.decode(obs, z), fresh.decode(obs, z), rtol=0, atol=0)
    reloaded = SkillModel.load(out / "skill_model.pt")
    torch.testing.assert_close(model.decode(obs, z), reloaded.decode(obs, z), rtol=0, atol=0)
    # states are normalised with train-data statistics
    assert model.encoder.obs_norm.std.min() < 0.5 and model.decoder.obs_norm.mean.abs().max() > 0


def test_existing_run_is_refused_without_resume_or_force(synthetic_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    cfg = str(_config(tmp_path))
    args = [
        "pretrain",
        "--dataset",
        str(synthetic_dataset.path),
        "--out",
        str(out),
        "--config",
        cfg,
        "--epochs",
        "1",
        "--no-progress",
    ]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--resume" in err and "--force" in err and err.count("\n") == 1
    assert main(args + ["--force"]) == 0
    assert (
        main(
            [
                "pretrain",
                "--dataset",
                str(synthetic_dataset.path),
                "--out",
                str(tmp_path / "none"),
                "--resume",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "nothing to resume" in capsys.readouterr().err
    other = str(_config(tmp_path, {"optim": {"lr": 3e-4}}, "other.yml"))
    assert (
        main(
            [
                "pretrain",
                "--dataset",
                str(synthetic_dataset.path),
                "--out",
                str(out),
                "--config",
                other,
                "--epochs",
                "2",
                "--resume",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "optim.lr" in capsys.readouterr().err
    # --force with a bad config leaves the old run in place
    bad = str(_config(tmp_path, {"optim": {"lr_rate": 1.0}}, "bad.yml"))
    assert (
        main(
            [
                "pretrain",
                "--dataset",
                str(synthetic_dataset.path),
                "--out",
                str(out),
                "--config",
                bad,
                "--force",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "lr_rate" in capsys.readouterr().err and (out / "skill_model.pt").is_file()
    if not torch.cuda.is_available():
        assert main(args + ["--force", "--device", "cuda"]) == 2
        assert "no CUDA GPU" in capsys.readouterr().err


def _weights(model: SkillModel) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_equals_uninterrupted_and_seed_repeats(synthetic_dataset, tmp_path):
    cfg = _config(tmp_path)
    straight = pretrain(synthetic_dataset.path, tmp_path / "a", cfg, epochs=4, seed=3, progress=False)
    pretrain(synthetic_dataset.path, tmp_path / "b", cfg, epochs=2, seed=3, progress=False)
    resumed = pretrain(synthetic_dataset.path, tmp_path / "b", None, epochs=4, resume=True, progress=False)
    again = pretrain(synthetic_dataset.path, tmp_path / "c", cfg, epochs=4, seed=3, progress=False)
    other = pretrain(synthetic_dataset.path, tmp_path / "d", cfg, epochs=4, seed=4, progress=False)
    ref = _weights(straight)
    assert straight.dpm is not None and straight.dpm.n_refits_ == 4
    for model in (resumed, again):
        weights = _weights(model)
        assert all(torch.equal(ref[k], weights[k]) for k in ref)
        np.testing.assert_array_equal(model.dpm.means_, straight.dpm.means_)
    assert not all(torch.equal(ref[k], v) for k, v in _weights(other).items())
    drop_time = lambda rows: [{k: v for k, v in r.items() if not k.endswith("time_s")} for r in rows]  # noqa: E731
    assert drop_time(_rows(tmp_path / "a")) == drop_time(_rows(tmp_path / "b"))
    assert [entry["epoch"] for entry in read_machine_records(tmp_path / "b")] == [0, 2]  # each part's machine
    with pytest.raises(HeliosError, match="already has 4 epochs"):
        pretrain(synthetic_dataset.path, tmp_path / "b", None, epochs=3, resume=True, progress=False)


def test_resume_keeps_the_runs_thread_count(synthetic_dataset, tmp_path):
    # Two runs started with --threads 1 on 2 cores and resumed without it would each take torch's
    # default (all cores) and fight for them, several times slower.
    cfg = _config(tmp_path)
    pretrain(synthetic_dataset.path, tmp_path / "run", cfg, epochs=1, seed=0, progress=False, threads=1)
    try:
        torch.set_num_threads(2)
        pretrain(synthetic_dataset.path, tmp_path / "run", None, epochs=2, resume=True, progress=False)
        assert torch.get_num_threads() == 1
        torch.set_num_threads(2)  # a count given on resume wins
        pretrain(synthetic_dataset.path, tmp_path / "run", None, epochs=3, resume=True, progress=False, threads=2)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_reconstruction_improves_on_structured_data(synthetic_dataset, tmp_path):
    cfg = _config(tmp_path, {"optim": {"steps_per_epoch": 60, "batch_size": 64}})
    pretrain(synthetic_dataset.path, tmp_path / "run", cfg, epochs=6, seed=0, progress=False)
    rows = _rows(tmp_path / "run")
    # the NLL's error part (0.5 x MSE) above its constant 0.5 log(2 pi)
    first, last = (float(rows[i]["rec_loss"]) - HALF_LOG_2PI for i in (0, -1))
    assert last < 0.4 * first, (first, last)
    assert float(rows[-1]["val_rec_loss"]) - HALF_LOG_2PI < 0.5 * (float(rows[0]["val_rec_loss"]) - HALF_LOG_2PI)


def test_spirl_config_has_no_dpm(synthetic_dataset, tmp_path):
    cfg = _config(tmp_path, {"dpm": {"enabled": False}})
    model = pretrain(synthetic_dataset.path, tmp_path / "run", cfg, epochs=2, progress=False)
    assert model.dpm is None and model.n_components == 1
    rows = _rows(tmp_path / "run")
    assert {r["num_clusters"] for r in rows} == {"1"} and {r["dpm_refit"] for r in rows} == {"0"}


def test_data_that_does_not_fit_the_config(synthetic_dataset, tmp_path):
    with pytest.raises(HeliosError, match="data.obs_dim=59"):
        pretrain(synthetic_dataset.path, tmp_path / "run", "kitchen", epochs=1, progress=False)
    with pytest.warns(UserWarning, match="skipped 12"), pytest.raises(HeliosError, match="no episode .* has the 100 steps"):
        pretrain(synthetic_dataset.path, tmp_path / "run", {"net": {"horizon": 100}}, epochs=1, progress=False)
    assert not (tmp_path / "run" / "skill_model.pt").exists()


def test_cli_without_dataset_uses_the_default(synthetic_dataset, tmp_path, monkeypatch):
    calls = []

    def ensure_play_data(dataset=None, env_id=None, progress=True):
        assert dataset is None  # nothing named: the domain's default play data is asked for
        calls.append(1)
        return str(synthetic_dataset.path)

    domains = pytest.importorskip("sb3_helios.domains")
    monkeypatch.setattr(domains, "ensure_play_data", ensure_play_data)
    code = main(
        [
            "pretrain",
            "--out",
            str(tmp_path / "run"),
            "--config",
            str(_config(tmp_path)),
            "--epochs",
            "1",
            "--no-progress",
            "--threads",
            "1",
        ]
    )
    assert code == 0 and calls == [1]
    assert SkillModel.load(tmp_path / "run" / "skill_model.pt").metadata["dataset_id"] == "tests/synthetic-v0"


def test_cli_without_config_uses_the_datas_domain_config(kitchen_dataset, synthetic_dataset, tmp_path, capsys):
    # The README's `helios-sb3 pretrain --out runs/prior` must train what the benchmark trains:
    # the kitchen config (positions only), not the generic defaults (all 59 entries).
    out = tmp_path / "run"
    assert (
        main(
            [
                "pretrain",
                "--dataset",
                str(kitchen_dataset.path),
                "--out",
                str(out),
                "--epochs",
                "1",
                "--no-progress",
                "--threads",
                "1",
            ]
        )
        == 0
    ), capsys.readouterr().err
    written = yaml.safe_load((out / "config.yml").read_text())
    assert written == load_config("kitchen").to_dict() | {"optim": written["optim"]}
    assert len(written["net"]["obs_features"]) == 30 and SkillModel.load(out / "skill_model.pt").obs_dim == 59
    # On --resume the run's own config stays the default (here not the kitchen one).
    tiny = tmp_path / "tiny"
    base = ["pretrain", "--dataset", str(synthetic_dataset.path), "--out", str(tiny), "--no-progress"]
    assert main(base + ["--config", str(_config(tmp_path)), "--epochs", "1"]) == 0
    assert main(base + ["--epochs", "2", "--resume"]) == 0, capsys.readouterr().err
    assert len(_rows(tiny)) == 2
    # Data of no registered domain without --config: the generic defaults, the dims read from the data, and a note.
    capsys.readouterr()
    other = tmp_path / "other"
    assert main(base[:4] + [str(other), "--epochs", "1", "--no-progress"]) == 0
    assert "the data is of no registered domain" in capsys.readouterr().err
    written = yaml.safe_load((other / "config.yml").read_text())
    assert written["data"]["obs_dim"] is None and written["net"]["obs_features"] is None
    assert SkillModel.load(other / "skill_model.pt").obs_dim == 6  # the synthetic data's
    # The kitchen config on other data: one line naming the mismatch and the fix.
    assert main(base[:4] + [str(tmp_path / "other2"), "--config", "kitchen", "--epochs", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "data.obs_dim=59" in err and "data.obs_dim: null" in err


def test_flat_prior_config_dispatches_to_the_action_prior(kitchen_dataset, tmp_path, capsys):
    from sb3_helios.baselines import FlatActionPrior

    cfg = tmp_path / "flat.yml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "kind": "flat_action_prior",
                "net": {"hidden_size": 16, "prior_layers": 1},
                "optim": {"batch_size": 32, "steps_per_epoch": 3},
            }
        )
    )
    out = tmp_path / "flat"
    argv = [
        "pretrain",
        "--dataset",
        str(kitchen_dataset.path),
        "--out",
        str(out),
        "--config",
        str(cfg),
        "--epochs",
        "2",
        "--no-progress",
    ]
    assert main(argv) == 0, capsys.readouterr().err
    assert "flat_prior.pt" in capsys.readouterr().out
    prior = FlatActionPrior.load(out / "flat_prior.pt")
    assert (prior.obs_dim, prior.action_dim, prior.hidden_size, prior.n_hidden) == (59, 9, 16, 1)
    assert len(prior.metadata["metrics"]) == 2 and prior.metadata["dataset_id"] == "tests/kitchen-random-v0"
    assert not (out / "skill_model.pt").exists() and not (out / "checkpoint.pt").exists()
    # An existing prior is kept unless --force; the fit has no checkpoint to resume.
    assert main(argv) == 2 and "already exists" in capsys.readouterr().err
    assert main(argv + ["--resume"]) == 2 and "drop --resume" in capsys.readouterr().err
    assert main(argv + ["--force", "--epochs", "1"]) == 0
    assert len(FlatActionPrior.load(out / "flat_prior.pt").metadata["metrics"]) == 1
    # The skill-model loop refuses an action-prior config by name.
    with pytest.raises(HeliosError, match="trains a flat action prior"):
        pretrain(kitchen_dataset.path, tmp_path / "skills", config="flat_prior")


def test_margins_spelled_in_extra_kwargs_are_the_same_config():
    """Configs and checkpoints written before the margins were fields carried them in ``dpm.extra_kwargs``:
    they load to the same config (so such a checkpoint resumes under today's config) and reach the mixture."""
    old = load_config({"dpm": {"extra_kwargs": {"component_margin": 0.25, "merge_margin": 0.05}}})
    new = load_config({"dpm": {"component_margin": 0.25, "merge_margin": 0.05}})
    assert old.to_dict() == new.to_dict() and old.dpm.extra_kwargs == {}
    assert load_config(old.to_dict()).to_dict() == new.to_dict()
    assert load_config({"dpm": {"extra_kwargs": {"component_margin": 0.25}}}).to_dict() != load_config().to_dict()


def test_pretrain_on_several_datasets_resumes_on_them(synthetic_dataset, make_minari_dataset, tmp_path, capsys):
    """`--dataset A B` trains on both; --resume without --dataset takes both again; one of them alone is refused."""
    from conftest import synthetic_episodes

    from sb3_helios.skills.pretrain import resume_dataset

    other = make_minari_dataset("tests/synthetic-more-v0", synthetic_episodes(n_episodes=4, seed=1))
    out, cfg = tmp_path / "run", str(_config(tmp_path))
    both = [str(synthetic_dataset.path), str(other.path)]
    base = ["pretrain", "--out", str(out), "--config", cfg, "--no-progress"]
    assert main([*base, "--dataset", *both, "--epochs", "1"]) == 0
    assert resume_dataset(out) == [str(Path(p).resolve()) for p in both]
    model = SkillModel.load(out / "skill_model.pt")
    assert model.metadata["dataset_id"] == "tests/synthetic-v0 + tests/synthetic-more-v0"
    assert model.metadata["episodes_per_dataset"] == [12, 4] and model.metadata["n_episodes"] == 16
    assert main(["pretrain", "--out", str(out), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert [r["epoch"] for r in _rows(out)] == ["0", "1"]
    capsys.readouterr()
    assert main(["pretrain", "--out", str(out), "--resume", "--epochs", "3", "--no-progress", "--dataset", both[0]]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "differs from the one the checkpoint was trained on" in err
