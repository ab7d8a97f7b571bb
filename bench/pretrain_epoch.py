"""Time one Phase I pretraining epoch: the gradient steps, the posterior samples, the DPM refit.

Uses the scripted kitchen dataset (``helios/kitchen-scripted-v2`` under MINARI_DATASETS_PATH)
when it exists, else an in-memory synthetic dataset of the same size (600 episodes x 250
steps, 59-D states, 9-D actions). Runs ``--epochs`` epochs of the real loop pieces with the
reference config (batch 128, steps = train steps // 128; the DPM refits on the
z ~ q of the epoch's steps, or with ``--samples windows`` on a fresh pass): epoch 0 ends with the first DPM fit
(K from 1, sF 0.1), later epochs with warm refits (sF 0.01).

    python bench/pretrain_epoch.py [--epochs 2] [--threads 2] [--dataset ID|PATH]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sb3_helios.common.io import atomic_write_text
from sb3_helios.data.minari_data import Episodes, SkillWindows, load_episodes, split_episodes
from sb3_helios.skills.pretrain import _fit_dpm, _seed_everything, _Trainer, load_config
from sb3_helios.skills.skill_model import SkillModel

RESULTS = Path(__file__).resolve().parent / "results" / "pretrain_epoch.md"
SCRIPTED_ID = "helios/kitchen-scripted-v2"


def synthetic_kitchen_like(n_episodes: int = 600, steps: int = 250, seed: int = 0) -> Episodes:
    """Smooth random 9-D actions in [-1, 1] and 59-D states integrating them (float32)."""
    rng = np.random.default_rng(seed)
    observations, actions = [], []
    mix = rng.normal(0, 0.3, (9, 59)).astype(np.float32)
    for _ in range(n_episodes):
        noise = rng.normal(0, 0.5, (steps, 9))
        act = np.zeros((steps, 9))
        for t in range(1, steps):  # an AR(1) process: actions persist like skills do
            act[t] = 0.9 * act[t - 1] + 0.3 * noise[t]
        act = np.clip(act, -1, 1).astype(np.float32)
        obs = np.concatenate([np.zeros((1, 59), np.float32), np.cumsum(act @ mix * 0.05, 0)], 0)
        observations.append(obs.astype(np.float32))
        actions.append(act)
    return Episodes(observations, actions, list(range(n_episodes)), f"synthetic({n_episodes}x{steps})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=None, help=f"Minari id or path (default: {SCRIPTED_ID} if present)")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--samples",
        choices=("training", "windows"),
        default="training",
        help="DPM posterior samples: the training steps' z (reference) or a fresh pass",
    )
    parser.add_argument("--steps", type=int, default=None, help="gradient steps per epoch (default: train steps // 128)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-save", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    cfg = load_config("kitchen")
    if args.steps:
        cfg.optim.steps_per_epoch = args.steps
    cfg.dpm.samples = args.samples
    t0 = time.perf_counter()
    source = args.dataset
    if source is None:
        root = Path(os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")).expanduser()
        source = SCRIPTED_ID if (root / SCRIPTED_ID / "data" / "metadata.json").is_file() else None
    episodes = load_episodes(source, "observation", cfg.net.horizon, 59, 9) if source else synthetic_kitchen_like()
    load_s = time.perf_counter() - t0
    train_eps, _ = split_episodes(episodes, cfg.data.val_fraction, cfg.data.split_seed)
    train = SkillWindows(train_eps, cfg.net.horizon)
    generator = _seed_everything(0)
    device = torch.device(args.device)
    model = SkillModel(episodes.obs_dim, episodes.action_dim, cfg.net)
    model.set_obs_normalization(*train_eps.obs_stats())
    trainer = _Trainer(cfg, train, None, model.to(device), device, seed=0)
    print(
        f"data: {episodes.dataset_id}: {len(episodes)} episodes, {episodes.n_steps} steps "
        f"({len(train)} train windows), loaded in {load_s:.1f} s; {trainer.steps_per_epoch} steps/epoch, "
        f"{args.threads} thread(s), device {args.device}"
    )

    rows = []
    for epoch in range(args.epochs):
        t0 = time.perf_counter()
        trainer.train_epoch(generator, keep_samples=True)
        t1 = time.perf_counter()
        if cfg.dpm.samples == "training":
            z = torch.cat(trainer.epoch_samples).numpy().astype(np.float64)
        else:
            z = trainer.posterior_samples(train, cfg.dpm.windows_per_epoch, generator)
        t2 = time.perf_counter()
        trainer.set_dpm(_fit_dpm(trainer.dpm, z, cfg.dpm, seed=0))
        t3 = time.perf_counter()
        row = dict(
            epoch=epoch,
            train_s=t1 - t0,
            ms_per_step=1000 * (t1 - t0) / trainer.steps_per_epoch,
            sample_s=t2 - t1,
            n_samples=len(z),
            fit_s=t3 - t2,
            k=trainer.dpm.n_components_,
            total_s=t3 - t0,
        )
        row["dpm_share"] = (row["sample_s"] + row["fit_s"]) / row["total_s"]
        rows.append(row)
        print(
            f"epoch {epoch}: train {row['train_s']:.1f} s ({row['ms_per_step']:.1f} ms/step), posterior samples "
            f"{row['sample_s']:.1f} s ({len(z)}), DPM {'fit' if epoch == 0 else 'refit'} {row['fit_s']:.1f} s "
            f"-> K={row['k']}; epoch {row['total_s']:.1f} s, DPM share {100 * row['dpm_share']:.0f} %"
        )

    if not args.no_save:
        command = "python bench/pretrain_epoch.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
        lines = [
            "# Phase I: one pretraining epoch",
            "",
            f"Command: `{command.strip()}`",
            "",
            f"- data: {episodes.dataset_id}: {len(episodes)} episodes, {episodes.n_steps} steps, "
            f"{len(train)} training windows (L = {cfg.net.horizon})",
            f"- config: `zoo_configs/pretrain/kitchen.yml` (batch {cfg.optim.batch_size}, "
            f"{trainer.steps_per_epoch} gradient steps/epoch, DPM posterior samples: {args.samples})",
            f"- machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
            f"{args.threads} thread(s), device {args.device}; {os.cpu_count()} cores shared with other jobs",
            "",
            "| epoch | train s | ms/step | posterior samples s | DPM fit s | K | epoch s | DPM share |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['epoch']} ({'first fit' if r['epoch'] == 0 else 'warm refit'}) | {r['train_s']:.1f} | "
                f"{r['ms_per_step']:.1f} | {r['sample_s']:.1f} | {r['fit_s']:.1f} | {r['k']} | {r['total_s']:.1f} | "
                f"{100 * r['dpm_share']:.0f} % |"
            )
        total = sum(r["total_s"] for r in rows[1:]) / max(1, len(rows) - 1) if len(rows) > 1 else rows[0]["total_s"]
        lines += [
            "",
            f"A refit epoch after the first takes about {total:.0f} s here; 100 epochs with the reference "
            "schedule (33 refits) take roughly 100 x the training time + 33 x the DPM time.",
            "",
        ]
        atomic_write_text("\n".join(lines), RESULTS)
        print(f"saved {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
