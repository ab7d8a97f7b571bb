"""The fast update paths give the numbers of plain, straightforward implementations of the same update.

``plain_helios_update`` is HeliosSAC's update written the SB3-SAC way (two regulariser calls, one
prior forward per batch, ``.item()`` per loss, weight gradients of the critic in the actor's
backward pass, for-loop Adam, ``polyak_update``); ``plain_pretrain_step`` (``bench/_reference.py``,
shared with ``bench/pretrain_throughput.py``) is one Phase I step as before issue 17: ``nn.GRU``,
the decoder on concatenated, repeated inputs, for-loop RAdam. Each test runs the library's path and the plain one from the same weights, data
and random streams and compares every parameter afterwards.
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
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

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
from _reference import plain_optimizer, plain_pretrain_step  # noqa: E402


def _trainer(seed: int = 0, kitchen: bool = False, **net):
    from conftest import synthetic_episodes

    from sb3_helios.data.minari_data import Episodes, SkillWindows
    from sb3_helios.skills.pretrain import _Trainer, load_config
    from sb3_helios.skills.skill_model import SkillModel

    if kitchen:  # the default config's networks and batch on 59-D states and 9-D actions
        rng = np.random.default_rng(seed)
        episodes = [(np.cumsum(rng.normal(0, 0.05, (41, 59)), 0).astype(np.float32),
                     np.clip(rng.normal(0, 0.4, (40, 9)), -1, 1).astype(np.float32)) for _ in range(8)]
        overrides = {"optim": {"steps_per_epoch": 2}, "net": dict(net)}
    else:
        episodes = synthetic_episodes(n_episodes=6, length=40)
        overrides = {"data": {"obs_dim": 6, "action_dim": 2},
                     "net": {"latent_dim": 3, "horizon": 4, "hidden_size": 32, "decoder_layers": 2,
                             "prior_layers": 2, "obs_features": None, **net},
                     "optim": {"batch_size": 16, "steps_per_epoch": 3}}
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
    optimizer = plain_optimizer(plain.model, plain.cfg.optim.lr)
    fast_means, plain_losses = [], []
    for epoch in range(epochs):  # RAdam's moments carry over from one epoch to the next
        th.manual_seed(10 + epoch)
        fast_means.append(fast.train_epoch(th.Generator().manual_seed(20 + epoch))["loss"])
        th.manual_seed(10 + epoch)
        gen = th.Generator().manual_seed(20 + epoch)
        plain_losses.append(float(np.mean([plain_pretrain_step(plain, optimizer, gen)
                                           for _ in range(plain.steps_per_epoch)])))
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


@pytest.mark.parametrize("net", [{}, {"obs_features": None}, {"encoder_uses_states": False, "batch_norm": False}],
                         ids=["kitchen", "all-features", "actions-only-no-bn"])
def test_kitchen_sized_step_matches_the_plain_step(net):
    """The default config's sizes (L 10, hidden 128, 5 + 6 layers, batch 128, 30 of 59 features)."""
    fast, plain = _trainer(kitchen=True, **net), _trainer(kitchen=True, **net)
    assert fast.cfg.optim.batch_size == 128 and fast.cfg.net.horizon == 10
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    fast_losses, plain_losses = _run_both(fast, plain)
    np.testing.assert_allclose(fast_losses, plain_losses, rtol=1e-5)
    _assert_same_state(fast, plain, start)


def test_lstm_encoder_and_weight_decay_take_the_general_paths():
    """An LSTM encoder runs nn.LSTM; weight decay makes FlatRAdam run torch's step: same numbers."""
    fast, plain = _trainer(encoder_cell="lstm"), _trainer(encoder_cell="lstm")
    for trainer in (fast, plain):
        trainer.cfg.optim.weight_decay = 1e-2
    from sb3_helios.skills.fast_step import make_optimizer

    fast.optimizer = make_optimizer(fast.model.parameters(), lr=fast.cfg.optim.lr, weight_decay=1e-2)
    start = {k: v.clone() for k, v in plain.model.state_dict().items()}
    th.manual_seed(1)
    fast.train_epoch(th.Generator().manual_seed(2))
    th.manual_seed(1)
    gen = th.Generator().manual_seed(2)
    optimizer = plain_optimizer(plain.model, plain.cfg.optim.lr, weight_decay=1e-2)
    for _ in range(plain.steps_per_epoch):
        plain_pretrain_step(plain, optimizer, gen)
    _assert_same_state(fast, plain, start)


def test_fused_gru_gradients():
    """The encoder's GRU node: float64 gradcheck, and nn.GRU's values and gradients in float32."""
    from sb3_helios.skills.fast_step import _GRULastHidden, gru_last_hidden

    th.manual_seed(0)
    rnn = th.nn.GRU(7, 5, batch_first=True).double()
    x = th.randn(4, 6, 7, dtype=th.double, requires_grad=True)
    assert th.autograd.gradcheck(_GRULastHidden.apply, (x, *rnn.parameters()))
    rnn = th.nn.GRU(39, 128, batch_first=True)
    x = th.randn(128, 10, 39)
    grad = th.randn(128, 128)
    fast, plain = gru_last_hidden(rnn, x), rnn(x)[0][:, -1]
    th.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    for a, b in zip(th.autograd.grad(fast, list(rnn.parameters()), grad),
                    th.autograd.grad(plain, list(rnn.parameters()), grad)):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_flat_radam_keeps_torchs_state_dict_both_ways():
    """FlatRAdam steps like for-loop RAdam; its state dict loads into torch's RAdam and back (checkpoints)."""
    from sb3_helios.skills.fast_step import FlatRAdam

    th.manual_seed(0)
    shapes = [(8, 3), (3,), (5, 8), (1,)]
    ref = [th.randn(s, requires_grad=True) for s in shapes]
    flat = [p.detach().clone().requires_grad_() for p in ref]
    torch_opt = th.optim.RAdam(ref, lr=1e-2, foreach=True)  # main's checkpoints: foreach RAdam
    flat_opt = FlatRAdam(flat, lr=1e-2)

    def step(params, opt, k):
        gen = th.Generator().manual_seed(k)
        for p in params:
            p.grad = th.randn(p.shape, generator=gen)
        opt.step()

    for k in range(8):  # past RAdam's rectification threshold (step 6)
        step(ref, torch_opt, k)
        step(flat, flat_opt, k)
    for a, b in zip(flat, ref):
        th.testing.assert_close(a, b, **PRETRAIN_TOL)
    # torch's state -> FlatRAdam (resuming a run from main) and FlatRAdam's -> torch's.
    resumed = [p.detach().clone().requires_grad_() for p in ref]
    resumed_opt = FlatRAdam(resumed, lr=1e-2)
    resumed_opt.load_state_dict(copy.deepcopy(torch_opt.state_dict()))  # as through torch.save / load
    back = [p.detach().clone().requires_grad_() for p in flat]
    back_opt = th.optim.RAdam(back, lr=1e-2, foreach=False)
    back_opt.load_state_dict(copy.deepcopy(flat_opt.state_dict()))
    assert set(flat_opt.state_dict()["state"][0]) == {"step", "exp_avg", "exp_avg_sq"}
    for k in range(8, 11):
        for params, opt in ((ref, torch_opt), (resumed, resumed_opt), (flat, flat_opt), (back, back_opt)):
            step(params, opt, k)
    for group in (resumed, flat, back):
        for a, b in zip(group, ref):
            th.testing.assert_close(a, b, **PRETRAIN_TOL)
    assert float(resumed_opt.state[resumed[0]]["step"]) == 11.0


def test_flat_radam_after_a_step_with_a_missing_gradient():
    """A step where one parameter has no gradient runs torch's step; the steps then differ per parameter."""
    from sb3_helios.skills.fast_step import FlatRAdam

    th.manual_seed(0)
    ref = [th.randn(s, requires_grad=True) for s in [(4, 3), (3,)]]
    flat = [p.detach().clone().requires_grad_() for p in ref]
    opts = [th.optim.RAdam(ref, lr=1e-2, foreach=False), FlatRAdam(flat, lr=1e-2)]
    for k in range(10):
        for params, opt in zip((ref, flat), opts):
            gen = th.Generator().manual_seed(k)
            for i, p in enumerate(params):
                p.grad = None if (k == 3 and i == 1) else th.randn(p.shape, generator=gen)
            opt.step()
    for a, b in zip(flat, ref):
        th.testing.assert_close(a, b, **PRETRAIN_TOL)
    assert [float(opts[1].state[p]["step"]) for p in flat] == [10.0, 9.0]


def test_pretrain_resumes_a_checkpoint_of_the_foreach_optimizer(tmp_path):
    """A checkpoint written with main's foreach RAdam restores into the fast trainer and continues like plain."""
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


# ------------------------------------------------------------------------------------ overlap
def _overlap_model(toy_skill_model, make_toy_env, vec: str = "dummy", seed: int = 0) -> HeliosSAC:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_helios.helios_sac.overlap import subproc_vec_env

    def factory():
        return SkillActionWrapper(TimeLimit(make_toy_env(), 12), toy_skill_model)

    env = DummyVecEnv([factory]) if vec == "dummy" else subproc_vec_env([factory], start_method="fork")
    return HeliosSAC("MlpPolicy", env, skill_model=toy_skill_model, batch_size=16, learning_starts=10,
                     policy_kwargs=dict(net_arch=[32, 32]), seed=seed)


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
    np.testing.assert_array_equal(buf.next_observations[: buf.pos - 1][chain], buf.observations[1: buf.pos][chain])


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

    model = enable_overlap(SAC("MlpPolicy", TimeLimit(make_toy_env(), 12), batch_size=16, learning_starts=10,
                               policy_kwargs=dict(net_arch=[32, 32]), seed=0))
    seen = _updates_at_each_action(model)
    model.learn(30)
    assert type(model).__name__ == "OverlappedSAC" and model._n_updates == 20
    assert seen == [0] + list(range(19))  # SAC's policy acts after learning_starts, one update behind
