"""The fast update paths give the numbers of plain, straightforward implementations of the same update.

``plain_helios_update`` (``bench/_reference.py``, shared with ``bench/train_throughput.py``) is
HeliosSAC's update written the SB3-SAC way (two regulariser calls, one prior forward per batch,
``.item()`` per loss, weight gradients of the critic in the actor's backward pass, for-loop Adam,
``polyak_update``); ``plain_pretrain_step`` (``bench/_reference.py``, shared with
``bench/pretrain_throughput.py``) is one Phase I step as before the speed work: the
networks' forward passes as they were then (normalise then select, the decoder on concatenated,
repeated inputs, out-of-place LeakyReLU), for-loop RAdam. Each test runs the library's path and
the plain one from the same weights, data and random streams and compares every parameter afterwards.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.logger import configure

from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.helios_sac import HeliosSAC

# The fused Adam and the batched prior forward round differently from the plain path.
TOL = dict(rtol=1e-5, atol=1e-6)
# RAdam's step lr * m / sqrt(v) magnifies the rounding differences of foreach and for-loop code
# where v is small (seen: 1.3e-6 after 6 steps on weights of size ~0.1).
PRETRAIN_TOL = dict(rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------------------------ Phase I
# The plain step lives in bench/_reference.py (the baseline of bench/pretrain_throughput.py too).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from _reference import (  # noqa: E402
    plain_decode,
    plain_encode,
    plain_helios_update,
    plain_optimizer,
    plain_pretrain_step,
    plain_prior,
    plain_reconstruct,
    plain_sac_optimizers,
)


def _trainer(seed: int = 0, kitchen: bool = False, optim: dict | None = None, **net):
    from conftest import synthetic_episodes

    from sb3_helios.data.minari_data import Episodes, SkillWindows
    from sb3_helios.skills.pretrain import _Trainer, load_config
    from sb3_helios.skills.skill_model import SkillModel

    if kitchen:  # the default config's networks and batch on 59-D states and 9-D actions
        rng = np.random.default_rng(seed)
        episodes = [
            (
                np.cumsum(rng.normal(0, 0.05, (41, 59)), 0).astype(np.float32),
                np.clip(rng.normal(0, 0.4, (40, 9)), -1, 1).astype(np.float32),
            )
            for _ in range(8)
        ]
        overrides = {"optim": {"steps_per_epoch": 2, **(optim or {})}, "net": dict(net)}
    else:
        episodes = synthetic_episodes(n_episodes=6, length=40)
        overrides = {
            "data": {"obs_dim": 6, "action_dim": 2},
            "net": {
                "latent_dim": 3,
                "horizon": 4,
                "hidden_size": 32,
                "decoder_layers": 2,
                "prior_layers": 2,
                "obs_features": None,
                **net,
            },
            "optim": {"batch_size": 16, "steps_per_epoch": 3, **(optim or {})},
        }
    n = len(episodes)
    eps = Episodes([o for o, _ in episodes], [a for _, a in episodes], list(range(n)), "synthetic")
    cfg = load_config("kitchen", overrides)
    th.manual_seed(seed)
    model = SkillModel(eps.obs_dim, eps.action_dim, cfg.net)
    model.set_obs_normalization(*eps.obs_stats())
    return _Trainer(cfg, SkillWindows(eps, cfg.net.horizon), None, model, th.device("cpu"), seed)


def _two_dpm_components(dim: int):
    from sb3_helios.skills.dpm import DirichletProcessMixture

    rng = np.random.default_rng(0)
    latents = np.r_[rng.normal(-1, 0.3, (200, dim)), rng.normal(1, 0.3, (200, dim))]
    return DirichletProcessMixture(random_state=0, min_birth_atoms=50).fit(latents)


def _run_both(fast, plain, epochs: int = 2) -> tuple[list[float], list[float]]:
    """``epochs`` library epochs against the plain step from the same seeds; the losses of each."""
    optimizer = plain_optimizer(plain.model, plain.cfg.optim.lr, plain.cfg.optim.weight_decay)
    fast_means, plain_losses = [], []
    for epoch in range(epochs):  # RAdam's moments carry over from one epoch to the next
        th.manual_seed(10 + epoch)
        fast_means.append(fast.train_epoch(th.Generator().manual_seed(20 + epoch))["loss"])
        th.manual_seed(10 + epoch)
        gen = th.Generator().manual_seed(20 + epoch)
        plain_losses.append(float(np.mean([plain_pretrain_step(plain, optimizer, gen) for _ in range(plain.steps_per_epoch)])))
    return fast_means, plain_losses


def _assert_same_state(fast, plain, start):
    after, expected = fast.model.state_dict(), plain.model.state_dict()
    assert after.keys() == expected.keys() == start.keys()  # the state-dict keys are unchanged
    for prefix in ("encoder.", "decoder.", "prior."):
        assert any(not th.equal(expected[k], start[k]) for k in expected if k.startswith(prefix)), prefix
    for key in expected:  # parameters and BatchNorm running statistics
        th.testing.assert_close(after[key], expected[key], **PRETRAIN_TOL, msg=lambda m, key=key: f"{key}: {m}")


@pytest.mark.parametrize("with_dpm", [False, True], ids=["normal-kl", "dpm-kl"])
def test_pretrain_step_matches_the_plain_step(with_dpm):
    fast, plain = _trainer(), _trainer()
    if with_dpm:
        dpm = _two_dpm_components(3)
        fast.set_dpm(dpm)
        plain.set_dpm(dpm)
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    fast_losses, plain_losses = _run_both(fast, plain)
    np.testing.assert_allclose(fast_losses, plain_losses, rtol=1e-5)
    _assert_same_state(fast, plain, start)


@pytest.mark.parametrize(
    "net",
    [{}, {"obs_features": None}, {"encoder_uses_states": False, "batch_norm": False}],
    ids=["kitchen", "all-features", "actions-only-no-bn"],
)
def test_kitchen_sized_step_matches_the_plain_step(net):
    """The default config's sizes (L 10, hidden 128, 5 + 6 layers, batch 128, 30 of 59 features)."""
    fast, plain = _trainer(kitchen=True, **net), _trainer(kitchen=True, **net)
    assert fast.cfg.optim.batch_size == 128 and fast.cfg.net.horizon == 10
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    fast_losses, plain_losses = _run_both(fast, plain)
    np.testing.assert_allclose(fast_losses, plain_losses, rtol=1e-5)
    _assert_same_state(fast, plain, start)


def test_lstm_encoder_and_weight_decay_match_the_plain_step():
    optim = {"weight_decay": 1e-2}
    fast, plain = _trainer(encoder_cell="lstm", optim=optim), _trainer(encoder_cell="lstm", optim=optim)
    assert fast.optimizer.defaults["weight_decay"] == 1e-2
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    _run_both(fast, plain, epochs=1)
    _assert_same_state(fast, plain, start)


@pytest.mark.parametrize("train", [True, False], ids=["train", "eval"])
@pytest.mark.parametrize(
    "net",
    [{}, {"obs_features": None, "squash_actions": False}, {"batch_norm": False}],
    ids=["kitchen", "all-features-unsquashed", "no-bn"],
)
def test_networks_match_their_plain_forward(train, net):
    """encode / decode / reconstruct / prior_params (what training, evaluation and Phase II run)
    against the plain forward passes: the same values and the same gradients."""
    from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

    cfg = SkillNetConfig(**{"obs_features": tuple(range(0, 9)) + tuple(range(18, 39)), **net})
    th.manual_seed(0)
    model = SkillModel(59, 9, cfg)
    model.set_obs_normalization(th.randn(59), 0.5 + th.rand(59))
    if not train:  # BatchNorm's running statistics away from (0, 1)
        model.train()
        with th.no_grad():
            for _ in range(3):
                model.prior_params(th.randn(256, 59) * 2 + 1)
                model.decode(th.randn(256, 59) * 2 + 1, th.randn(256, cfg.latent_dim))
    model.train(train)
    plain_model = copy.deepcopy(model)
    gen = th.Generator().manual_seed(1)
    states = th.randn(64, cfg.horizon + 1, 59, generator=gen) * 2 + 1
    actions = th.rand(64, cfg.horizon, 9, generator=gen) * 2 - 1
    z = th.randn(64, cfg.latent_dim, generator=gen)
    outs = []
    for m, plain in ((model, False), (plain_model, True)):
        if plain:
            enc = plain_encode(m.encoder, states, actions)
            rec = plain_reconstruct(m, states, z)
            dec = plain_decode(m.decoder, states[:, 1], z)
            pri = plain_prior(m.prior, states[:, 0])
        else:
            enc = m.encode(states, actions)
            rec = m.reconstruct(states, z)
            dec = m.decode(states[:, 1], z)
            pri = m.prior_params(states[:, 0])
        values = [*enc, rec, dec, *pri]
        loss = sum((v * th.linspace(-1, 1, v.numel()).view_as(v)).sum() for v in values)
        loss.backward()
        outs.append((values, {k: p.grad for k, p in m.named_parameters()}, {k: b.clone() for k, b in m.named_buffers()}))
    (values, grads, buffers), (p_values, p_grads, p_buffers) = outs
    for a, b in zip(values, p_values):
        th.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert grads.keys() == p_grads.keys()
    # float32 sums over 640 rows: the elements that cancel (a Linear's bias before a BatchNorm has a
    # gradient of 0) differ by rounding of the gradients' scale, seen ~2e-6 of it.
    atol = 1e-5 * max(float(g.abs().max()) for g in p_grads.values())
    for key in grads:
        th.testing.assert_close(grads[key], p_grads[key], rtol=1e-4, atol=atol, msg=lambda m, key=key: f"{key}: {m}")
    for key in buffers:  # BatchNorm's running statistics after the train-mode passes
        th.testing.assert_close(buffers[key], p_buffers[key], rtol=1e-5, atol=1e-6)
    # act() on one observation and a batch: the decoder's numbers
    with th.no_grad():
        single = model.act(states[0, 0].numpy(), z[0].numpy())
        expected = plain_decode(model.decoder.eval(), states[:1, 0], z[:1])[0].numpy()
    np.testing.assert_allclose(single, expected, rtol=1e-5, atol=1e-6)


def test_pretrain_resumes_a_checkpoint_of_the_foreach_optimizer(tmp_path):
    """A checkpoint written with torch's foreach RAdam restores into the trainer and continues like plain."""
    fast, plain = _trainer(), _trainer()
    old_opt = th.optim.RAdam(plain.model.parameters(), lr=plain.cfg.optim.lr, foreach=True)
    th.manual_seed(3)
    gen = th.Generator().manual_seed(4)
    for _ in range(7):
        plain_pretrain_step(plain, old_opt, gen)
    ckpt = plain.state(1, gen, [], {})
    ckpt["optimizer"] = old_opt.state_dict()
    th.save(ckpt, tmp_path / "checkpoint.pt")
    loaded = th.load(tmp_path / "checkpoint.pt", weights_only=False)
    fast_gen = th.Generator()
    fast.restore(loaded, fast_gen)
    th.manual_seed(5)
    fast.train_epoch(fast_gen)
    th.manual_seed(5)
    for _ in range(plain.steps_per_epoch):
        plain_pretrain_step(plain, old_opt, gen)
    for key, value in plain.model.state_dict().items():
        th.testing.assert_close(fast.model.state_dict()[key], value, **PRETRAIN_TOL)


# ------------------------------------------------------------------------------------ Phase II
def _model(toy_skill_model, make_toy_env, **kwargs) -> HeliosSAC:
    env = SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)
    model = HeliosSAC("MlpPolicy", env, skill_model=toy_skill_model, batch_size=32, learning_starts=10_000,
                      policy_kwargs=dict(net_arch=[64, 64]), seed=0, **kwargs)  # fmt: skip
    model.learn(80)  # warm-up skills only: fills the buffer, trains nothing
    model.set_logger(configure(None, []))
    return model


def _state(model: HeliosSAC) -> dict[str, th.Tensor]:
    out = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    if model.log_ent_coef is not None:
        out["log_ent_coef"] = model.log_ent_coef.detach().clone()
    return out


@pytest.mark.parametrize("kwargs", [
    dict(kl_estimator="mc"), dict(kl_estimator="analytic"), dict(kl_estimator="mc", ent_coef=0.05),
    dict(regularization="entropy"), dict(kl_estimator="mc", target_update_interval=2),
    dict(kl_estimator="mc", temperature_lr=3e-3),
], ids=["mc", "analytic", "fixed-alpha", "entropy", "target-every-2", "temperature-lr"])  # fmt: skip
def test_helios_update_matches_the_plain_update(toy_skill_model, make_toy_env, kwargs):
    """Every parameter after 2 x 3 gradient steps (Adam moments carried over) is the plain update's."""
    fast = _model(toy_skill_model, make_toy_env, **kwargs)
    plain = _model(toy_skill_model, make_toy_env, **kwargs)
    assert fast.policy.optimizer_kwargs.get("fused") is True  # the default this test covers
    plain_sac_optimizers(plain)
    assert not any(
        g["fused"] or g["foreach"] for g in plain.critic.optimizer.param_groups + plain.actor.optimizer.param_groups
    )
    start = _state(fast)
    for key, value in _state(plain).items():
        assert th.equal(value, start[key]), key
    for calls in range(2):
        for model, update in ((fast, fast.train), (plain, lambda g, b: plain_helios_update(plain, g, b))):
            np.random.seed(100 + calls)  # the replay buffer samples with numpy's global stream
            th.manual_seed(200 + calls)
            update(3, 32)
    after, expected = _state(fast), _state(plain)
    moved = [k for k in expected if not th.equal(expected[k], start[k])]
    assert any("actor." in k for k in moved) and any("critic." in k for k in moved)
    assert any("critic_target." in k for k in moved)
    for key in expected:
        th.testing.assert_close(after[key], expected[key], **TOL, msg=lambda m, key=key: f"{key}: {m}")
    assert fast._n_updates == plain._n_updates == 6


@pytest.mark.parametrize("regularization", ["prior", "entropy"])
def test_helios_update_logs_the_plain_values(toy_skill_model, make_toy_env, regularization):
    """One host copy after the loop logs the means that the plain update's per-step ``.item()`` calls give."""
    fast = _model(toy_skill_model, make_toy_env, regularization=regularization)
    plain = _model(toy_skill_model, make_toy_env, regularization=regularization)
    plain_sac_optimizers(plain)
    for model in (fast, plain):
        np.random.seed(0)
        th.manual_seed(0)
        if model is fast:
            model.train(4, 32)
        else:
            expected = plain_helios_update(model, 4, 32)
    logged = dict(fast.logger.name_to_value)
    reg_key = "train/kl_prior" if regularization == "prior" else "train/entropy"
    sign = 1.0 if regularization == "prior" else -1.0
    pairs = {"train/alpha": expected["alpha"], "train/ent_coef": expected["alpha"],
             "train/actor_loss": expected["actor_loss"], "train/critic_loss": expected["critic_loss"],
             reg_key: sign * expected["reg"], "train/ent_coef_loss": expected["ent_coef_loss"]}  # fmt: skip
    for key, value in pairs.items():
        assert logged[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    assert logged["train/n_updates"] == 4


# ------------------------------------------------------------------------------------ overlap
def _overlap_model(toy_skill_model, make_toy_env, vec: str = "dummy", seed: int = 0) -> HeliosSAC:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_helios.helios_sac.overlap import subproc_vec_env

    def factory():
        return SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)

    env = DummyVecEnv([factory]) if vec == "dummy" else subproc_vec_env([factory], start_method="fork")
    return HeliosSAC(
        "MlpPolicy",
        env,
        skill_model=toy_skill_model,
        batch_size=16,
        learning_starts=10,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=seed,
    )


def _updates_at_each_action(model: HeliosSAC) -> list[int]:
    """Wrap ``policy.predict`` to record how many updates the policy had when it picked each action."""
    seen: list[int] = []
    predict = model.policy.predict

    def recording(*args, **kwargs):
        seen.append(model._n_updates)
        return predict(*args, **kwargs)

    model.policy.predict = recording  # type: ignore[method-assign]
    return seen


def test_overlapped_actions_lag_the_exact_ones_by_one_update(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import PrefetchVecEnv, enable_overlap

    exact = _overlap_model(toy_skill_model, make_toy_env)
    fast = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
    seen_exact, seen_fast = _updates_at_each_action(exact), _updates_at_each_action(fast)
    exact.learn(30)
    fast.learn(30)
    assert isinstance(fast.env, PrefetchVecEnv) and not fast.env.pending
    assert type(fast).__name__ == "OverlappedHeliosSAC" and isinstance(fast, HeliosSAC)
    # The policy acts from step 11 on (warm-up: the prior); exact: after update k it picks action k + 11.
    assert seen_exact == list(range(20))
    assert seen_fast == [0] + list(range(19))  # the first action after warm-up is sent before update 1
    assert fast._n_updates == exact._n_updates == 20 and fast.num_timesteps == exact.num_timesteps == 30
    assert fast.num_env_steps == exact.num_env_steps == 90
    buf = fast.replay_buffer
    # Stored transitions chain: each next observation is the following observation (within episodes).
    chain = ~buf.dones[: buf.pos - 1, 0].astype(bool)
    np.testing.assert_array_equal(buf.next_observations[: buf.pos - 1][chain], buf.observations[1 : buf.pos][chain])


def test_overlapped_runs_repeat_under_a_seed_and_save_as_plain(toy_skill_model, make_toy_env, tmp_path):
    from sb3_helios.helios_sac.overlap import enable_overlap

    runs = []
    for _ in range(2):
        model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
        model.learn(25)
        runs.append({k: v.clone() for k, v in model.policy.state_dict().items()})
    for key in runs[0]:
        assert th.equal(runs[0][key], runs[1][key]), key
    model.save(tmp_path / "agent.zip")
    loaded = HeliosSAC.load(tmp_path / "agent.zip")
    assert type(loaded) is HeliosSAC and "_ahead" not in vars(loaded)
    model.learn(5, reset_num_timesteps=False)  # a second learn() continues without a stale step
    assert model.num_timesteps == 30 and not model.env.pending


def test_overlapped_collection_in_a_worker_process(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env, vec="subproc"))
    try:
        model.learn(30)
        assert model._n_updates == 20 and model.num_env_steps == 90
        assert model.env.venv.__class__.__name__ == "SubprocVecEnv" and not model.env.pending
    finally:
        model.env.close()


def test_overlap_is_for_off_policy_algorithms(make_toy_env):
    from stable_baselines3 import PPO

    from sb3_helios.common.errors import HeliosError
    from sb3_helios.helios_sac.overlap import enable_overlap

    with pytest.raises(HeliosError, match="off-policy"):
        enable_overlap(PPO("MlpPolicy", make_toy_env(), n_steps=8, batch_size=8))


def test_a_learn_stopped_in_its_update_continues_with_the_step_under_way(toy_skill_model, make_toy_env):
    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(_overlap_model(toy_skill_model, make_toy_env))
    update = model.train
    calls = {"n": 0}

    def failing_update(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return update(*args, **kwargs)

    model.train = failing_update  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        model.learn(30)
    assert model.env.pending and model._ahead is not None  # sent before the update that stopped
    del model.train
    model.learn(30 - model.num_timesteps, reset_num_timesteps=False)
    assert model.num_timesteps == 30 and not model.env.pending


def test_flat_sac_overlaps_too(make_toy_env):
    from stable_baselines3 import SAC

    from sb3_helios.helios_sac.overlap import enable_overlap

    model = enable_overlap(
        SAC(
            "MlpPolicy",
            TimeLimit(make_toy_env(), 12),
            batch_size=16,
            learning_starts=10,
            policy_kwargs=dict(net_arch=[32, 32]),
            seed=0,
        )
    )
    seen = _updates_at_each_action(model)
    model.learn(30)
    assert type(model).__name__ == "OverlappedSAC" and model._n_updates == 20
    assert seen == [0] + list(range(19))  # SAC's policy acts after learning_starts, one update behind
