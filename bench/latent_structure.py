"""Is the skill space multi-modal? Encode windows with a trained skill model and compare
cluster counts: the model's own DPM, a cold refit of our DPM, and diagonal GMMs by BIC.

Usage: python bench/latent_structure.py SKILL_MODEL.pt [--dataset ID] [--windows 20000] [--out MD]
       [--sF 0.1 ...] [--max-components 50] [--gmm-k 1 2 4 8 12] [--warm-refits 0]
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import torch
from sklearn.mixture import GaussianMixture

from sb3_helios import DirichletProcessMixture, SkillModel, SkillWindows, load_episodes


def command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> str:
    """The command line that reproduces this output (the fit options spelled out unless all are defaults)."""
    words = [
        "python bench/latent_structure.py",
        str(args.skill_model),
        "--dataset",
        args.dataset,
        "--windows",
        str(args.windows),
    ]
    if any(getattr(args, key) != parser.get_default(key) for key in ("sF", "max_components", "gmm_k")):
        words += ["--sF", *map(str, args.sF), "--max-components", str(args.max_components), "--gmm-k", *map(str, args.gmm_k)]
    if args.warm_refits:
        words += ["--warm-refits", str(args.warm_refits)]
    return " ".join(words)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("skill_model", type=Path)
    parser.add_argument("--dataset", default="helios/kitchen-scripted-v0")
    parser.add_argument("--windows", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("bench/results/latent_structure.md"))
    parser.add_argument("--sF", type=float, nargs="+", default=[0.1], help="prior covariance scales of the cold DPM fits")
    parser.add_argument("--max-components", type=int, default=50, help="truncation cap of the cold DPM fits")
    parser.add_argument(
        "--warm-refits",
        type=int,
        default=0,
        help="refit the model's own DPM warm this many times on the samples, with its moves and with stronger ones",
    )
    parser.add_argument("--gmm-k", type=int, nargs="+", default=[1, 2, 4, 8, 12], help="GMM sizes scored by BIC")
    args = parser.parse_args()
    torch.set_num_threads(1)

    model = SkillModel.load(args.skill_model)
    windows = SkillWindows(load_episodes(args.dataset), model.horizon)
    states, actions = windows.sample(args.windows, torch.Generator().manual_seed(0))
    with torch.no_grad():
        mu, log_std = model.encode(states, actions)
    mu, std = mu.numpy().astype(np.float64), log_std.exp().numpy().astype(np.float64)
    z = mu + std * np.random.default_rng(0).standard_normal(mu.shape)

    lines = [
        "# Structure of the skill latent space",
        "",
        "Command: `" + command(args, parser) + "`",
        "",
        f"- posterior-mean std per latent dim: {np.round(mu.std(0), 3).tolist()}",
        f"- mean posterior std per latent dim: {np.round(std.mean(0), 3).tolist()}",
    ]
    if model.dpm is not None:
        lines.append(
            f"- the model's DPM: K = {model.dpm.n_components_}, weights {np.round(np.sort(model.dpm.weights_)[::-1], 3).tolist()}"
        )
    for sF in args.sF:
        for data, name in ((mu, "posterior means"), (z, "posterior samples")):
            dpm = DirichletProcessMixture(random_state=0, sF=sF, max_components=args.max_components).fit(data)
            lines.append(
                f"- cold DPM fit (sF = {sF}, cap {args.max_components}) on {name}: K = {dpm.n_components_}, "
                f"weights {np.round(np.sort(dpm.weights_)[::-1], 3).tolist()}"
            )
    if model.dpm is not None and args.warm_refits > 0:
        for label, params in (("its own moves", {}),
                              ("stronger moves (50 merge pairs, 10 deletes per lap, 4 laps)",
                               {"merge_max_pairs": 50, "delete_max_per_lap": 10, "n_laps": 4})):  # fmt: skip
            dpm = copy.deepcopy(model.dpm).set_params(**params)
            ks = [dpm.partial_fit(z).n_components_ for _ in range(args.warm_refits)]
            lines.append(f"- the model's DPM refit warm on the posterior samples with {label}: K after each refit {ks}")
    lines += ["", "| diagonal GMM on posterior samples, K | BIC (lower is better) |", "|---:|---:|"]
    for k in args.gmm_k:
        bic = GaussianMixture(k, covariance_type="diag", random_state=0).fit(z).bic(z)
        lines.append(f"| {k} | {bic:.0f} |")
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
