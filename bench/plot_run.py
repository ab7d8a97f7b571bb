"""Plot one `helios-sb3 train` run folder: training-episode subtasks, evaluations, KL and alpha.

Usage: python bench/plot_run.py RUN_DIR OUT.png [--horizon 10]
RUN_DIR is an RL Zoo run folder (``logs/<algo>/<env>_<N>/``) with 0.monitor.csv,
evaluations.npz and progress.csv. The x axis counts env steps.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_monitor(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative env steps at each episode's end, and that episode's subtasks."""
    with path.open() as f:
        next(f)  # the JSON header line
        rows = list(csv.DictReader(f))
    lengths = np.array([int(r["l"]) for r in rows])
    return np.cumsum(lengths), np.array([float(r["subtasks"]) for r in rows])


def read_progress(path: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, value) of one logged key, rows where it is present."""
    with path.open() as f:
        rows = [r for r in csv.DictReader(f) if r.get(key)]
    return np.array([float(r["time/env_steps"]) for r in rows]), np.array([float(r[key]) for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--horizon", type=int, default=10, help="skill length L (evaluations.npz counts skills)")
    parser.add_argument("--window", type=int, default=50, help="episodes in the moving average")
    args = parser.parse_args()

    steps, subtasks = read_monitor(args.run_dir / "0.monitor.csv")
    window = max(1, min(args.window, len(subtasks)))
    smooth = np.convolve(subtasks, np.ones(window) / window, mode="valid")
    evals = np.load(args.run_dir / "evaluations.npz")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    ax.plot(steps[window - 1 :], smooth, label=f"training episodes (mean of {window})")
    ax.errorbar(
        evals["timesteps"] * args.horizon,
        evals["subtasks"].mean(1),
        yerr=evals["subtasks"].std(1),
        fmt="o-",
        capsize=3,
        label=f"deterministic eval ({evals['subtasks'].shape[1]} episodes)",
    )
    ax.set(xlabel="env steps", ylabel="subtasks completed (of 4)", title="subtasks")
    ax.grid(alpha=0.3)
    ax.legend()
    ax = axes[1]
    for key, style in (("train/kl_prior", "-"), ("train/alpha", "--")):
        x, y = read_progress(args.run_dir / "progress.csv", key)
        ax.plot(x, y, style, label=key)
    ax.set(xlabel="env steps", yscale="log", title="divergence to the prior and temperature")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
