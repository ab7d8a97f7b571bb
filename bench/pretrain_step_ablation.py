"""Which part of the Phase I speed-up pays: the plain step, main's before this change, and each piece added.

Interleaved blocks of 10 steps on one torch thread, median CPU time (``time.thread_time``) per step,
synthetic kitchen-shaped data and the reference config (as ``pretrain_throughput.py``):

- ``plain``: ``bench/_reference.py`` (nn.GRU, concatenated repeated decoder inputs, for-loop RAdam);
- ``foreach RAdam``: the same forward, torch's foreach RAdam (main before this change);
- ``FlatRAdam``: the same forward, ``fast_step.FlatRAdam``;
- ``+ forward, nn.GRU``: ``fast_step.phase1_forward`` with the GRU node switched off;
- ``+ GRU node``: everything (what ``_Trainer.train_epoch`` runs, without its bookkeeping);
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import plain_optimizer, plain_pretrain_step  # noqa: E402
from pretrain_epoch import synthetic_kitchen_like  # noqa: E402

import sb3_helios.skills.fast_step as fs  # noqa: E402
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
    flat_opt = fs.FlatRAdam(model.parameters(), lr=cfg.optim.lr)
    gru_fits = fs._fast_gru_fits

    def run(opt: torch.optim.Optimizer, fast_forward: bool = True, gru: bool = True) -> None:
        model.train()
        fs._fast_gru_fits = gru_fits if gru else (lambda rnn: False)
        for _ in range(10):
            states, actions = trainer.train.sample(cfg.optim.batch_size, gen)
            if fast_forward:
                mu, log_std, z, recon, pm, pl = fs.phase1_forward(model, states, actions)
            else:
                mu, log_std = model.encode(states, actions)
                z = mu + torch.exp(log_std) * torch.randn_like(mu)
                recon, (pm, pl) = model.reconstruct(states, z), model.prior_params(states[:, 0])
            loss = skill_loss(recon, actions, mu, log_std, pm, pl, cfg.loss)
            opt.zero_grad(set_to_none=True)
            loss.total.backward()
            opt.step()
            float(loss.total.detach())
        fs._fast_gru_fits = gru_fits

    variants = {
        "plain (bench/_reference.py)": lambda: [plain_pretrain_step(trainer, plain_opt, gen) for _ in range(10)],
        "foreach RAdam (main before)": lambda: run(foreach_opt, fast_forward=False),
        "FlatRAdam": lambda: run(flat_opt, fast_forward=False),
        "+ phase1_forward, nn.GRU": lambda: run(flat_opt, gru=False),
        "+ GRU node": lambda: run(flat_opt),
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
