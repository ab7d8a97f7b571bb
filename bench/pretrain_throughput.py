"""Phase I gradient steps per second: the library's step against a plain one, 1 vs 2 torch threads, +- DPM.

Synthetic data of the kitchen's shapes (59-D states, 9-D actions; ``pretrain_epoch.synthetic_kitchen_like``),
the reference config (``zoo_configs/pretrain/kitchen.yml``: L 10, batch 128, GRU encoder, 5-layer BN
decoder over all L steps, 6-layer prior, RAdam). Alternating blocks (the machine is shared) of:

- ``library``: ``_Trainer.train_epoch`` (what ``helios-sb3 pretrain`` runs: the networks of
  ``skills/networks.py`` and torch's ``RAdam(foreach=True)``);
- ``plain``: the step before the speed work (``bench/_reference.py``'s ``plain_pretrain_step``: the networks'
  forward as it was then, normalise-then-select, the decoder on concatenated repeated inputs,
  out-of-place LeakyReLU, for-loop RAdam; the same numbers, ``tests/test_speed_equivalence.py``,
  which imports it too);

each with the N(0, I) KL (before the first DPM fit) and with the DPM KL (after it: the
responsibilities of every batch come from the DPM on the CPU), at ``--threads`` (default 1 and 2).
CPU time and wall time per step; the ratios come from the CPU time of the process (one torch
thread: the CPU time of that thread), which the other jobs on a shared machine disturb less than
wall time. Writes bench/results/pretrain_throughput.md.

    python bench/pretrain_throughput.py [--steps 40] [--reps 4] [--threads 1 2] [--no-save]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import plain_optimizer, plain_pretrain_step  # noqa: E402
from pretrain_epoch import synthetic_kitchen_like  # noqa: E402

from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.data.minari_data import SkillWindows, split_episodes  # noqa: E402
from sb3_helios.skills.pretrain import _fit_dpm, _Trainer, load_config  # noqa: E402
from sb3_helios.skills.skill_model import SkillModel  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "pretrain_throughput.md"
#: The reference epoch (bench/results/pretrain_epoch.md) and the issue's reference run.
REFERENCE_EPOCH_STEPS = 1545
REFERENCE_TOTAL_STEPS = 480_000


def kitchen_trainer(episodes: Any, steps: int) -> tuple[_Trainer, torch.Generator, Any]:
    """The library's Phase I trainer on kitchen.yml (``steps`` gradient steps an epoch) after one warm-up epoch,
    its batch generator, and the first DPM fit of that epoch's z (as after epoch 0); no DPM set on the trainer."""
    cfg = load_config("kitchen")
    cfg.optim.steps_per_epoch = steps
    train_eps, _ = split_episodes(episodes, cfg.data.val_fraction, cfg.data.split_seed)
    torch.manual_seed(0)
    model = SkillModel(59, 9, cfg.net)
    model.set_obs_normalization(*train_eps.obs_stats())
    trainer = _Trainer(cfg, SkillWindows(train_eps, cfg.net.horizon), None, model, torch.device("cpu"), seed=0)
    generator = torch.Generator().manual_seed(0)
    trainer.train_epoch(generator, keep_samples=True)  # warm-up, and the z of a first DPM fit
    z = torch.cat(trainer.epoch_samples).numpy().astype(np.float64)
    return trainer, generator, _fit_dpm(None, z, cfg.dpm, seed=0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40, help="gradient steps per timed block")
    parser.add_argument("--reps", type=int, default=4, help="alternating blocks per variant")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--episodes", type=int, default=120, help="synthetic episodes of 250 steps")
    parser.add_argument("--no-save", action="store_true")
    args = parser.parse_args(argv)

    episodes = synthetic_kitchen_like(args.episodes, 250)
    trainer, generator, dpm = kitchen_trainer(episodes, args.steps)
    cfg, model = trainer.cfg, trainer.model
    plain_opt = plain_optimizer(model, cfg.optim.lr)

    def run(kind: str) -> None:
        if kind == "library":
            trainer.train_epoch(generator)
        else:
            model.train()
            for _ in range(args.steps):
                plain_pretrain_step(trainer, plain_opt, generator)

    variants = [(kind, kl, threads) for threads in args.threads for kl in ("normal", "dpm") for kind in ("plain", "library")]
    times: dict[tuple[str, str, int], dict[str, list[float]]] = {v: {"cpu": [], "wall": []} for v in variants}
    load = [os.getloadavg()[0]]
    t_start = time.perf_counter()
    for _ in range(args.reps):
        for kind, kl, threads in variants:
            torch.set_num_threads(threads)
            trainer.set_dpm(dpm if kl == "dpm" else None)
            c0, w0 = time.process_time(), time.perf_counter()
            run(kind)
            times[(kind, kl, threads)]["cpu"].append(1000 * (time.process_time() - c0) / args.steps)
            times[(kind, kl, threads)]["wall"].append(1000 * (time.perf_counter() - w0) / args.steps)
        load.append(os.getloadavg()[0])
    total_s = time.perf_counter() - t_start
    med = {v: {m: float(np.median(t[m])) for m in ("cpu", "wall")} for v, t in times.items()}

    command = "python bench/pretrain_throughput.py " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    lines = [
        "# Phase I: gradient steps per second",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, CPU; {os.cpu_count()} cores "
        f"shared with other jobs: load average (1 min) {', '.join(f'{x:.1f}' for x in load)} over the run "
        f"({total_s / 60:.1f} min). Ratios come from alternating blocks of {args.steps} steps ({args.reps} each).",
        f"Data: {episodes.dataset_id} (59-D states, 9-D actions); config kitchen.yml (L {cfg.net.horizon}, batch "
        f"{cfg.optim.batch_size}); DPM rows: a fit with K = {dpm.n_components_} components.",
        "",
        "| step | KL | threads | CPU ms/step | steps/s (CPU) | wall ms/step | steps/s (wall) | s per 1,545-step epoch | h per 480 k steps |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for kind, kl, threads in variants:
        m = med[(kind, kl, threads)]
        lines.append(
            f"| {kind} | {'N(0, I)' if kl == 'normal' else 'DPM'} | {threads} | {m['cpu']:.1f} | {1000 / m['cpu']:.1f} | {m['wall']:.1f} | "
            f"{1000 / m['wall']:.1f} | {REFERENCE_EPOCH_STEPS * m['wall'] / 1000:.1f} | "
            f"{REFERENCE_TOTAL_STEPS * m['wall'] / 3.6e6:.2f} |"
        )
    t0 = args.threads[0]
    ratio_cpu = {kl: med[("plain", kl, t0)]["cpu"] / med[("library", kl, t0)]["cpu"] for kl in ("normal", "dpm")}
    ratio_wall = {kl: med[("plain", kl, t0)]["wall"] / med[("library", kl, t0)]["wall"] for kl in ("normal", "dpm")}
    lines += [
        "",
        f"Plain (original) vs library Phase I gradient steps/s at {t0} thread, from CPU time: "
        f"N(0, I) KL {1000 / med[('plain', 'normal', t0)]['cpu']:.1f} -> {1000 / med[('library', 'normal', t0)]['cpu']:.1f} "
        f"steps/s, **{ratio_cpu['normal']:.2f}x**; DPM KL {ratio_cpu['dpm']:.2f}x (target >= 2x). "
        f"From wall time: {ratio_wall['normal']:.2f}x and {ratio_wall['dpm']:.2f}x.",
        "CPU time counts both threads of a 2-thread run; with the cores shared, 2 threads can lose badly "
        "(OpenMP threads wait for a core), compare the wall columns.",
        "",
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
