"""Benchmark: our memoized-VB DP mixture against scikit-learn's BayesianGaussianMixture.

Synthetic "skill embeddings": 8 unequal, moderately overlapping diagonal Gaussians in 10-D.
Runs a cold fit (from K = 1) on 50k and 500k points, a warm refit on a fresh 150k sample
(starting from the 500k fit, as the skill-model pretraining does every epoch), and sklearn's
DP-BGM (20 components, diag) on the same data, cold and with ``warm_start``.

    nice python bench/dpm_bench.py [--quick]

Writes ``bench/results/dpm_bench.md`` and ``bench/results/dpm_bench.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import BayesianGaussianMixture

from sb3_helios.common.io import atomic_write_text
from sb3_helios.skills.dpm import DirichletProcessMixture

TRUE_K = 8
WEIGHTS = np.array([0.25, 0.18, 0.15, 0.12, 0.10, 0.09, 0.07, 0.04])
RESULTS = Path(__file__).resolve().parent / "results"


def make_embeddings(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n points of a fixed 8-cluster mixture (means ~ N(0, 0.8^2), stds in [0.2, 0.5])."""
    layout = np.random.default_rng(123)
    means = layout.normal(0.0, 0.8, (TRUE_K, 10))
    stds = layout.uniform(0.2, 0.5, (TRUE_K, 10))
    rng = np.random.default_rng(seed)
    y = rng.choice(TRUE_K, n, p=WEIGHTS)
    return means[y] + stds[y] * rng.normal(size=(n, 10)), y


def run_ours(model: DirichletProcessMixture, X: np.ndarray, y: np.ndarray, warm: bool) -> dict:
    t = time.perf_counter()
    model.partial_fit(X) if warm else model.fit(X)
    seconds = time.perf_counter() - t
    return {
        "time_s": seconds,
        "components": int(model.n_components_),
        "clusters_w>1%": int((model.weights_ > 0.01).sum()),
        "ari": float(adjusted_rand_score(y, model.predict(X))),
    }


def run_sklearn(model: BayesianGaussianMixture, X: np.ndarray, y: np.ndarray) -> dict:
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X)
    seconds = time.perf_counter() - t
    return {
        "time_s": seconds,
        "components": int(model.n_components),
        "clusters_w>1%": int((model.weights_ > 0.01).sum()),
        "ari": float(adjusted_rand_score(y, model.predict(X))),
        "n_iter": int(model.n_iter_),
        "converged": bool(model.converged_),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10x smaller data (smoke test)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    scale = 10 if args.quick else 1
    n_small, n_big, n_warm = 50_000 // scale, 500_000 // scale, 150_000 // scale

    data = {n: make_embeddings(n, seed=n) for n in (n_small, n_big)}
    X_warm, y_warm = make_embeddings(n_warm, seed=7)
    rows: list[tuple[str, int, dict]] = []

    for n in (n_small, n_big):
        X, y = data[n]
        ours = DirichletProcessMixture(random_state=args.seed)
        rows.append(("ours: cold fit from K=1", n, run_ours(ours, X, y, warm=False)))
        if n == n_big:
            rows.append(
                ("ours: warm refit (partial_fit) from the 500k fit", n_warm, run_ours(ours, X_warm, y_warm, warm=True))
            )
        bgm = BayesianGaussianMixture(
            n_components=20,
            covariance_type="diag",
            weight_concentration_prior_type="dirichlet_process",
            random_state=args.seed,
        )
        rows.append(("sklearn BGM (DP, 20 comps, diag): cold fit", n, run_sklearn(bgm, X, y)))
        if n == n_big:
            bgm.set_params(warm_start=True)
            rows.append(("sklearn BGM: warm_start refit from the 500k fit", n_warm, run_sklearn(bgm, X_warm, y_warm)))
        for name, size, r in rows[-2 if n == n_small else -4 :]:
            print(
                f"{name:52s} n={size:>7d}  {r['time_s']:7.2f} s  K={r['components']:>2d}  "
                f"w>1%={r['clusters_w>1%']:>2d}  ARI={r['ari']:.4f}",
                flush=True,
            )

    command = (
        "nice python bench/dpm_bench.py" + (" --quick" if args.quick else "") + (f" --seed {args.seed}" if args.seed else "")
    )
    lines = [
        "# DPM benchmark: memoized VB (ours) vs sklearn BayesianGaussianMixture",
        "",
        f"Command: `{command}`  ",
        f"Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}; "
        "2 shared CPU cores (timings are noisy).",
        "",
        f"Data: {TRUE_K} diagonal Gaussians in 10-D, weights {WEIGHTS.tolist()}, means ~ "
        "N(0, 0.8^2), per-dim stds in [0.2, 0.5] (moderately overlapping).",
        "Ours: defaults (gamma0=5, sF=0.1, 2 laps, batches of 25k, birth/merge/delete). "
        "sklearn: n_components=20, covariance_type='diag', DP weight prior, defaults otherwise "
        "(max_iter=100, n_init=1).",
        "Clusters: `K` is the number of components kept (ours: the truncation after moves; "
        "sklearn: always 20); `w>1%` counts components with weight > 1 % (the rule for "
        "sklearn). ARI: adjusted Rand index of `predict` vs the true labels.",
        "",
        "| method | n | time (s) | K | clusters (w > 1 %) | ARI | note |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, size, r in rows:
        note = ""
        if "n_iter" in r:
            note = f"{r['n_iter']} EM iters, converged={r['converged']}"
        lines.append(
            f"| {name} | {size:,} | {r['time_s']:.2f} | {r['components']} | {r['clusters_w>1%']} | {r['ari']:.4f} | {note} |"
        )
    lines.append("")
    text = "\n".join(lines)
    print("\n" + text)
    suffix = "_quick" if args.quick else ""
    atomic_write_text(text, args.out / f"dpm_bench{suffix}.md")
    atomic_write_text(
        json.dumps({"command": command, "rows": [{"method": name, "n": size, **r} for name, size, r in rows]}, indent=2),
        args.out / f"dpm_bench{suffix}.json",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
