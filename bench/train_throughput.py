"""Throughput of `helios-sb3 train` against the raw env, and of one HeliosSAC update before / after the speed work.

Measures, in one process (interleaved where it compares two versions, since the machine is shared):
  1. one HeliosSAC update (batch 256, critic 256 x 6, 10-sample MC KL, reference-size skill
     model): the plain implementation before the speed work (two regulariser calls, a prior forward per
     batch, `.item()` per loss, critic weight gradients in the actor pass, for-loop Adam,
     `polyak_update`: `bench/_reference.py`'s `plain_helios_update`, which the equivalence tests
     check) against the library's `HeliosSAC.train`,
     `--update-reps` alternating blocks, CPU time (process) and wall time;
  2. raw FrankaKitchen-v1 env steps/s with random actions (before and after the runs);
  3. env steps/s of `sb3_helios.train.train` (the call behind `helios-sb3 train`) for HELIOS
     (reference config, untrained reference-size skill model: speed only), exact mode and
     `overlap=True` (the env in a worker process while the update runs), timed after
     `learning_starts`;
  4. the same for flat SAC (`sac.yml`: one update of the 6 x 256 nets per env step) exact, and
     overlapped with fused Adam (`optimizer_kwargs=dict(fused=True)`, a config-only change).
Writes bench/results/train_throughput.md.

    python bench/train_throughput.py [--raw-steps 3000] [--warmup-steps 1000] [--train-steps 3000]
        [--sac-steps 600] [--update-reps 6] [--device cpu] [--no-save]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import plain_helios_update  # noqa: E402

from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.envs.kitchen import make_kitchen_env  # noqa: E402
from sb3_helios.envs.skill_wrapper import SkillActionWrapper  # noqa: E402
from sb3_helios.helios_sac import HeliosSAC  # noqa: E402
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig  # noqa: E402
from sb3_helios.train import train  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "train_throughput.md"


# ------------------------------------------------------------------ 1. one update, before / after
def reference_skill_model() -> SkillModel:
    """Reference sizes (nz 10, L 10, width 128, decoder 5 / prior 6 layers, position features); untrained."""
    th.manual_seed(0)
    return SkillModel(59, 9, SkillNetConfig(obs_features=tuple(range(0, 9)) + tuple(range(18, 39)))).eval()


def update_model(device: str, plain: bool) -> HeliosSAC:
    """HeliosSAC with helios.yml's update settings and a replay buffer of 5000 random skill transitions."""
    skill_model = reference_skill_model()
    env = SkillActionWrapper(make_kitchen_env(), skill_model)
    model = HeliosSAC(
        "MlpPolicy", env, skill_model=skill_model, kl_estimator="mc", n_kl_samples=10, batch_size=256,
        learning_starts=0, gamma=0.998995, ent_coef="auto_0.01", target_divergence=5.0, seed=0, device=device,
        policy_kwargs=dict(net_arch=dict(qf=[256] * 6), optimizer_kwargs=dict(fused=False) if plain else None),
    )  # fmt: skip
    if plain:  # torch's default (for-loop) Adam everywhere and out-of-place critic activations, as before
        model.ent_coef_optimizer = th.optim.Adam([model.log_ent_coef], lr=model.lr_schedule(1))
        for module in [*model.critic.modules(), *model.critic_target.modules()]:
            if isinstance(module, th.nn.LeakyReLU):
                module.inplace = False
    model.set_logger(configure(None, []))
    rb, rng, n = model.replay_buffer, np.random.default_rng(0), 5000
    rb.observations[:n] = rng.normal(size=rb.observations[:n].shape)
    rb.next_observations[:n] = rng.normal(size=rb.next_observations[:n].shape)
    rb.actions[:n] = rng.uniform(-1, 1, size=rb.actions[:n].shape)
    rb.rewards[:n] = rng.normal(size=rb.rewards[:n].shape)
    rb.skill_steps[:n] = 10
    rb.pos = n
    env.close()
    return model


def time_updates(reps: int, per_block: int, device: str) -> dict[str, dict[str, list[float]]]:
    """Alternating blocks of ``per_block`` updates of the plain and the library update; ms per update."""
    models = {"before": update_model(device, plain=True), "after": update_model(device, plain=False)}
    calls = {"before": lambda m: plain_helios_update(m, 1, 256), "after": lambda m: m.train(1, 256)}
    out: dict[str, dict[str, list[float]]] = {k: {"cpu": [], "wall": []} for k in models}
    for key, model in models.items():  # warm-up
        for _ in range(5):
            calls[key](model)
    for _ in range(reps):
        for key, model in models.items():
            c0, w0 = time.process_time(), time.perf_counter()
            for _ in range(per_block):
                calls[key](model)
            if device.startswith("cuda"):
                th.cuda.synchronize()
            out[key]["cpu"].append(1000 * (time.process_time() - c0) / per_block)
            out[key]["wall"].append(1000 * (time.perf_counter() - w0) / per_block)
    return out


# ------------------------------------------------------------------ 2.-4. env and train rates
def raw_env_rate(n_steps: int, seed: int = 0) -> float:
    """Env steps/s of FrankaKitchen-v1 (flat observation, default tasks, 280-step episodes), random actions."""
    env = make_kitchen_env()
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(n_steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return n_steps / elapsed


class AfterWarmupTimer(BaseCallback):
    """Wall time and env steps from the first step after ``learning_starts`` to the end of training,
    and the part of it spent in the gradient steps (``model.train``)."""

    def __init__(self) -> None:
        super().__init__()
        self.t0: float | None = None
        self.steps0 = 0
        self.elapsed = 0.0
        self.env_steps = 0
        self.train_s = 0.0
        self.train_calls = 0

    def _env_steps(self) -> int:
        return int(getattr(self.model, "num_env_steps", self.model.num_timesteps))

    def _on_training_start(self) -> None:
        update = self.model.train

        def timed_update(*args: object, **kwargs: object) -> None:
            start = time.perf_counter()
            update(*args, **kwargs)
            if self.t0 is not None:
                self.train_s += time.perf_counter() - start
                self.train_calls += 1

        self.model.train = timed_update  # instance attribute: SB3's learn loop calls self.train(...)

    def _on_step(self) -> bool:
        if self.t0 is None and self.model.num_timesteps > self.model.learning_starts:
            self.t0, self.steps0 = time.perf_counter(), self._env_steps()
        return True

    def _on_training_end(self) -> None:
        del self.model.train  # back to the class method before the model is saved
        assert self.t0 is not None, "training ended before learning_starts"
        self.elapsed = time.perf_counter() - self.t0
        self.env_steps = self._env_steps() - self.steps0


def train_rate(
    algo: str, tmp: Path, warmup: int, steps: int, device: str, overlap: bool, extra: dict[str, Any] | None = None
) -> AfterWarmupTimer:
    """One `train` run; returns its timer (env steps/s after learning_starts = env_steps / elapsed)."""
    timer = AfterWarmupTimer()
    kwargs: dict[str, Any] = {}
    if algo == "helios":
        tmp.mkdir(parents=True, exist_ok=True)
        prior = tmp / "skill_model.pt"
        if not prior.exists():
            reference_skill_model().save(prior)
        kwargs["prior"] = prior
    train(
        algo, n_timesteps=warmup + steps, seed=0, hyperparams={"learning_starts": warmup, **(extra or {})},
        eval_freq=0, log_folder=tmp / f"logs_{algo}_{int(overlap)}", device=device, verbose=0, callback=timer,
        overlap=overlap, **kwargs,
    )  # fmt: skip
    return timer


def sleep_check(tmp: Path, warmup: int, steps: int, sleep_ms: float) -> dict[bool, float]:
    """ms per skill, exact and overlapped, with the update replaced by a ``sleep_ms`` sleep (needs no free core).

    The mechanism alone: overlapped, a skill should cost about max(env + decoder, sleep) instead of the sum.
    """
    original = HeliosSAC.train

    def sleeping_update(self: HeliosSAC, gradient_steps: int, batch_size: int = 64) -> None:
        time.sleep(sleep_ms / 1000)
        self._n_updates += gradient_steps

    HeliosSAC.train = sleeping_update  # type: ignore[method-assign]
    try:
        out = {}
        for overlap in (False, True):
            timer = train_rate("helios", tmp / f"sleep{int(overlap)}", warmup, steps, "cpu", overlap)
            out[overlap] = 1000 * timer.elapsed / max(timer.env_steps / SkillNetConfig().horizon, 1)
        return out
    finally:
        HeliosSAC.train = original  # type: ignore[method-assign]


def _median(values: list[float]) -> float:
    return float(np.median(values))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw-steps", type=int, default=3000, help="env steps per raw measurement")
    parser.add_argument("--warmup-steps", type=int, default=1000, help="env steps before learning starts (not timed)")
    parser.add_argument("--train-steps", type=int, default=3000, help="helios env steps timed after learning starts")
    parser.add_argument("--sac-steps", type=int, default=600, help="flat sac env steps timed after learning starts")
    parser.add_argument("--update-reps", type=int, default=6, help="alternating blocks of 20 updates, before/after")
    parser.add_argument(
        "--sleep-ms", type=float, default=60.0, help="update replaced by this sleep in the mechanism check (0: skip it)"
    )
    parser.add_argument("--device", default="cpu", help="torch device of the agent (default cpu)")
    parser.add_argument("--num-threads", type=int, default=1, help="torch CPU threads (default 1, as `helios-sb3 train`)")
    parser.add_argument("--no-save", action="store_true", help="print only")
    args = parser.parse_args(argv)
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)

    load = [os.getloadavg()[0]]
    t_start = time.perf_counter()
    updates = time_updates(args.update_reps, 20, args.device)
    load.append(os.getloadavg()[0])
    raw_before = raw_env_rate(args.raw_steps)
    rates: dict[str, AfterWarmupTimer] = {}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for overlap in (False, True):
            rates[f"helios/{'overlap' if overlap else 'exact'}"] = train_rate(
                "helios", tmp, args.warmup_steps, args.train_steps, args.device, overlap
            )
            load.append(os.getloadavg()[0])
        arch = "[256, 256, 256, 256, 256, 256]"
        fused = {
            "policy_kwargs": f"dict(net_arch=dict(pi={arch}, qf={arch}), activation_fn=nn.LeakyReLU, "
            "optimizer_kwargs=dict(fused=True))"
        }
        sac_warmup = max(300, args.warmup_steps // 2)
        rates["sac/exact"] = train_rate("sac", tmp, sac_warmup, args.sac_steps, args.device, False)
        rates["sac/overlap+fused"] = train_rate("sac", tmp, sac_warmup, args.sac_steps, args.device, True, fused)
        load.append(os.getloadavg()[0])
        sleeping = (
            sleep_check(tmp, min(args.warmup_steps, 500), min(args.train_steps, 800), args.sleep_ms)
            if args.sleep_ms > 0
            else {}
        )
    raw_after = raw_env_rate(args.raw_steps)
    load.append(os.getloadavg()[0])
    total_s = time.perf_counter() - t_start

    raw = (raw_before + raw_after) / 2
    horizon = SkillNetConfig().horizon
    upd = {k: {m: _median(v[m]) for m in ("cpu", "wall")} for k, v in updates.items()}
    speedup_cpu = upd["before"]["cpu"] / upd["after"]["cpu"]
    speedup_wall = upd["before"]["wall"] / upd["after"]["wall"]
    rate = {k: t.env_steps / t.elapsed for k, t in rates.items()}
    upd_in_run = {k: 1000 * t.train_s / max(t.train_calls, 1) for k, t in rates.items()}

    command = "python bench/train_throughput.py " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    lines = [
        "# `helios-sb3 train` throughput vs the raw env; one HeliosSAC update before / after the speed work",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {th.get_num_threads()} torch thread(s) in the "
        f"learner, torch {th.__version__}, agent device `{args.device}`; {os.cpu_count()} CPU cores shared with other "
        f"jobs: load average (1 min) {', '.join(f'{x:.1f}' for x in load)} over the run ({total_s / 60:.1f} min). "
        "Absolute numbers move with the load; the before/after ratios come from interleaved measurements.",
        "",
        "## One HeliosSAC update (batch 256, critic 256 x 6, 10-sample MC KL, reference-size skill model)",
        "",
        f"{args.update_reps} alternating blocks of 20 updates each; median ms per update.",
        "",
        "| update | CPU ms | wall ms | blocks (CPU ms) |",
        "|---|---:|---:|---|",
        f"| before (plain: 2 prior passes, `.item()` x 5, critic weight grads in the actor pass, for-loop Adam, out-of-place critic LeakyReLU) | "
        f"{upd['before']['cpu']:.1f} | {upd['before']['wall']:.1f} | {', '.join(f'{x:.1f}' for x in updates['before']['cpu'])} |",
        f"| after (`HeliosSAC.train`) | {upd['after']['cpu']:.1f} | {upd['after']['wall']:.1f} | "
        f"{', '.join(f'{x:.1f}' for x in updates['after']['cpu'])} |",
        "",
        f"**Speed-up of one update: {speedup_cpu:.2f}x (CPU time), {speedup_wall:.2f}x (wall)** (target >= 1.5x: "
        f"{'met' if min(speedup_cpu, speedup_wall) >= 1.5 else 'not met'}).",
        "",
        "## Env steps per second",
        "",
        "| measurement | env steps timed | env steps/s | / raw | update ms in the run |",
        "|---|---:|---:|---:|---:|",
        f"| raw env, random actions (before / after) | {args.raw_steps} each | {raw_before:.0f} / {raw_after:.0f} | 1.00 | |",
    ]
    names = {
        "helios/exact": "`train` helios, exact mode (SB3's loop)",
        "helios/overlap": "`train` helios, `overlap=True` (env in a worker process)",
        "sac/exact": "`train` sac (sac.yml, one update per env step), exact",
        "sac/overlap+fused": "`train` sac, `overlap=True` + fused Adam (policy_kwargs)",
    }
    for key, timer in rates.items():
        lines.append(f"| {names[key]} | {timer.env_steps} | {rate[key]:.0f} | {rate[key] / raw:.2f} | {upd_in_run[key]:.1f} |")
    h_ratio = rate["helios/overlap"] / raw
    lines += [
        "",
        f"Helios: overlapped / exact = {rate['helios/overlap'] / rate['helios/exact']:.2f}x; overlapped / raw = "
        f"{h_ratio:.2f} (target >= 0.55: {'met' if h_ratio >= 0.55 else 'not met'}). "
        f"Flat sac: {rate['sac/overlap+fused'] / rate['sac/exact']:.2f}x today's rate (target >= 1.5x).",
        f"Per skill ({horizon} env steps) the raw env needs {1000 * horizon / raw:.1f} ms; overlapped, a skill costs "
        f"max(env + decoder, update) plus the hand-over instead of their sum, when the worker has a core of its own.",
        "",
    ]
    if sleeping:
        lines += [
            f"Mechanism check (needs no free core): with the update replaced by a {args.sleep_ms:.0f} ms sleep, a skill "
            f"takes {sleeping[False]:.1f} ms exact and {sleeping[True]:.1f} ms overlapped "
            f"({sleeping[False] / sleeping[True]:.2f}x).",
            "",
        ]
    lines += [
        f"Command: `{command.strip()}`",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_save:
        atomic_write_text(text, RESULTS)
        print(f"saved {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
