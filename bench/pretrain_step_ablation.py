"""Which part of the Phase I speed-up pays: the plain step, then each piece of the library's step added.

Interleaved blocks of 10 steps on one torch thread, median CPU time (``time.thread_time``) per step,
synthetic kitchen-shaped data and the reference config (as ``pretrain_throughput.py``):

- ``plain``: ``bench/_reference.py`` (the networks' forward before the speed work, for-loop RAdam);
- ``foreach RAdam``: the same forward, torch's ``RAdam(foreach=True)`` (the library's optimiser);
- ``+ library networks, LeakyReLU out of place``: ``encode`` / ``reconstruct`` / ``prior_params``
  of ``sb3_helios/skills/networks.py`` (features selected before normalising, the decoder's first
  layer split so z is projected once per window) with each ``nn.LeakyReLU``'s ``inplace`` off;
- ``+ in-place LeakyReLU``: the library's networks as they are (``train_epoch`` without its bookkeeping);
- ``train_epoch``: the library's loop itself.

    python bench/pretrain_step_ablation.py [--reps 15]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import plain_encode, plain_optimizer, plain_pretrain_step, plain_prior, plain_reconstruct  # noqa: E402
from pretrain_epoch import synthetic_kitchen_like  # noqa: E402

from sb3_helios.data.minari_data import SkillWindows, split_episodes  # noqa: E402
from sb3_helios.skills.losses import skill_loss  # noqa: E402
from sb3_helios.skills.pretrain import _Trainer, load_config  # noqa: E402
from sb3_helios.skills.skill_model import SkillModel  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=15)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config("kitchen")
    cfg.optim.steps_per_epoch = 10
    train_eps, _ = split_episodes(synthetic_kitchen_like(60, 250), cfg.data.val_fraction, cfg.data.split_seed)
    torch.manual_seed(0)
    model = SkillModel(59, 9, cfg.net)
    model.set_obs_normalization(*train_eps.obs_stats())
    trainer = _Trainer(cfg, SkillWindows(train_eps, cfg.net.horizon), None, model, torch.device("cpu"), 0)
    gen = torch.Generator().manual_seed(0)
    plain_opt = plain_optimizer(model, cfg.optim.lr)
    foreach_opt = torch.optim.RAdam(model.parameters(), lr=cfg.optim.lr, foreach=True)
    relus = [m for m in model.modules() if isinstance(m, nn.LeakyReLU)]

    def run(library_networks: bool, inplace: bool = True) -> None:
        model.train()
        for m in relus:
            m.inplace = inplace
        for _ in range(10):
            states, actions = trainer.train.sample(cfg.optim.batch_size, gen)
            if library_networks:
                mu, log_std = model.encode(states, actions)
                z = mu + torch.exp(log_std) * torch.randn_like(mu)
                recon, (pm, pl) = model.reconstruct(states, z), model.prior_params(states[:, 0])
            else:
                mu, log_std = plain_encode(model.encoder, states, actions)
                z = mu + torch.exp(log_std) * torch.randn_like(mu)
                recon, (pm, pl) = plain_reconstruct(model, states, z), plain_prior(model.prior, states[:, 0])
            loss = skill_loss(recon, actions, mu, log_std, pm, pl, cfg.loss)
            foreach_opt.zero_grad(set_to_none=True)
            loss.total.backward()
            foreach_opt.step()
            float(loss.total.detach())
        for m in relus:
            m.inplace = True

    variants = {
        "plain (bench/_reference.py)": lambda: [plain_pretrain_step(trainer, plain_opt, gen) for _ in range(10)],
        "foreach RAdam": lambda: run(False),
        "+ library networks, LeakyReLU out of place": lambda: run(True, inplace=False),
        "+ in-place LeakyReLU": lambda: run(True),
        "train_epoch (library)": lambda: trainer.train_epoch(gen),
    }
    for f in variants.values():
        f()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.reps):
        for name, f in variants.items():
            c0 = time.thread_time()
            f()
            times[name].append(100 * (time.thread_time() - c0))  # ms per step (10 steps)
    med = {k: float(np.median(v)) for k, v in times.items()}
    base = med["plain (bench/_reference.py)"]
    print("| variant | CPU ms/step | vs plain |\n|---|---:|---:|")
    for name, ms in med.items():
        print(f"| {name} | {ms:.2f} | {base / ms:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
