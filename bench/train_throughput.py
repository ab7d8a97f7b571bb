"""Throughput of `helios-sb3 train` against the raw env: env steps per second, SAC updates included.

Measures, in one process:
  1. raw FrankaKitchen-v1 env steps/s with random actions (before and after the training
     measurement, averaged, since the machine may be shared);
  2. env steps/s of `sb3_helios.train.train` (the library call behind `helios-sb3 train`) for
     HELIOS with a reference-size skill model (untrained weights: speed only) and the reference
     config (batch 256, critic 256 x 6, 10-sample MC KL, one gradient step per skill), timed only
     after `learning_starts`, so the decoder, the skill wrapper, Monitor, the logger and the
     gradient steps are all in the number.
Prints both and the ratio (target >= 0.9) and writes bench/results/train_throughput.md.

    python bench/train_throughput.py [--raw-steps 4000] [--warmup-steps 1000] [--train-steps 4000] [--device cpu]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sb3_helios.common.io import atomic_write_text
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig
from sb3_helios.train import train

RESULTS = Path(__file__).resolve().parent / "results" / "train_throughput.md"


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


def decoder_call_ms(skill_model: SkillModel, n_calls: int = 500) -> float:
    """Mean ms of one closed-loop decoder call on one observation (what the skill wrapper does per env step)."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n_calls, skill_model.obs_dim)).astype(np.float32)
    z = rng.normal(size=(n_calls, skill_model.latent_dim)).astype(np.float32)
    skill_model.act(obs[0], z[0])
    start = time.perf_counter()
    for i in range(n_calls):
        skill_model.act(obs[i], z[i])
    return 1000 * (time.perf_counter() - start) / n_calls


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
            self.t0, self.steps0 = time.perf_counter(), int(self.model.num_env_steps)
        return True

    def _on_training_end(self) -> None:
        del self.model.train  # back to the class method before the model is saved
        assert self.t0 is not None, "training ended before learning_starts"
        self.elapsed = time.perf_counter() - self.t0
        self.env_steps = int(self.model.num_env_steps) - self.steps0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw-steps", type=int, default=4000, help="env steps per raw measurement")
    parser.add_argument("--warmup-steps", type=int, default=1000, help="env steps before learning starts (not timed)")
    parser.add_argument("--train-steps", type=int, default=4000, help="env steps timed after learning starts")
    parser.add_argument("--device", default="cpu", help="torch device of the agent (default cpu)")
    parser.add_argument("--num-threads", type=int, default=1, help="torch CPU threads (default 1, as `helios-sb3 train`)")
    parser.add_argument("--no-save", action="store_true", help="print only")
    args = parser.parse_args(argv)
    if args.num_threads > 0:
        torch.set_num_threads(args.num_threads)

    load_before = os.getloadavg()[0]
    raw_before = raw_env_rate(args.raw_steps)
    timer = AfterWarmupTimer()
    with tempfile.TemporaryDirectory() as tmp:
        prior = Path(tmp) / "skill_model.pt"
        SkillModel(59, 9, SkillNetConfig()).save(prior)  # reference sizes: nz 10, L 10, width 128
        horizon = SkillNetConfig().horizon
        result = train(
            "helios", prior=prior, n_timesteps=args.warmup_steps + args.train_steps, seed=0,
            hyperparams={"learning_starts": args.warmup_steps}, eval_freq=0, log_folder=Path(tmp) / "logs",
            device=args.device, verbose=0, callback=timer,
        )  # fmt: skip
    raw_after = raw_env_rate(args.raw_steps)
    decoder_ms = decoder_call_ms(SkillModel(59, 9, SkillNetConfig()))
    raw = (raw_before + raw_after) / 2
    trained = timer.env_steps / timer.elapsed
    ratio = trained / raw
    grad_steps = timer.env_steps // horizon
    per_skill_ms = 1000 * timer.elapsed / max(grad_steps, 1)
    env_ms = 1000 * horizon / raw
    update_ms = 1000 * timer.train_s / max(timer.train_calls, 1)
    rest_ms = per_skill_ms - env_ms - horizon * decoder_ms - update_ms

    command = "python bench/train_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# `helios-sb3 train` throughput vs the raw env",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}, agent device `{args.device}`; {os.cpu_count()} CPU cores, load average "
        f"{load_before:.1f} at the start (a shared machine: absolute numbers move with the load).",
        "Env: FrankaKitchen-v1, default tasks, 280-step episodes.",
        "Agent: HELIOS (HeliosSAC, helios.yml: batch 256, critic 256 x 6, 10-sample MC KL, one gradient step",
        f"per skill), reference-size skill model (nz 10, L {horizon}, width 128; untrained weights).",
        "",
        "| measurement | env steps | env steps/s |",
        "|---|---:|---:|",
        f"| raw env, random actions (before / after) | {args.raw_steps} each | {raw_before:.0f} / {raw_after:.0f} |",
        f"| `train` after learning_starts (decoder + SAC updates) | {timer.env_steps} | {trained:.0f} |",
        "",
        f"**Ratio train / raw: {ratio:.2f}** (target >= 0.9: {'met' if ratio >= 0.9 else 'not met'}).",
        "",
        f"Per skill ({horizon} env steps), {per_skill_ms:.1f} ms in training:",
        "",
        "| part | ms per skill |",
        "|---|---:|",
        f"| {horizon} raw env steps | {env_ms:.1f} |",
        f"| {horizon} decoder calls (batch of one, measured apart) | {horizon * decoder_ms:.1f} |",
        f"| one gradient step (batch 256; {timer.train_calls} timed) | {update_ms:.1f} |",
        f"| the rest (wrappers, Monitor, buffer, callbacks, logger) | {rest_ms:.1f} |",
        "",
        f"The gradient step alone bounds the ratio by env / (env + update) = {env_ms / (env_ms + update_ms):.2f} "
        "here: with one update of batch 256 per skill (the reference), >= 0.9 needs the update, the decoder and",
        f"the bookkeeping together under {env_ms / 9:.1f} ms per skill, i.e. a GPU (`--device cuda`) or a faster CPU.",
        f"Run folder checked: {result.num_timesteps} agent steps, {result.env_steps} env steps.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_save:
        atomic_write_text(text, RESULTS)
        print(f"saved {RESULTS}")
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    sys.exit(main())
