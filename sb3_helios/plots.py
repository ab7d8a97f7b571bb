"""Every figure the CLI writes (PNG, Agg canvas, atomic writes).

Figures are drawn on a bare ``matplotlib.figure.Figure`` with the Agg canvas, so importing
this module never changes the caller's pyplot backend.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_helios.common.io import atomic_path


def _new_figure(width: float = 6.4, height: float = 4.0) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | os.PathLike) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return Path(path)


def _column(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    values = []
    for row in rows:
        try:
            values.append(float(row.get(key, math.nan)))
        except (TypeError, ValueError):
            values.append(math.nan)
    return np.asarray(values, dtype=np.float64)


def plot_pretrain_loss(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Phase I loss curves per epoch: total, reconstruction (train and validation), KL terms."""
    epochs = _column(rows, "epoch")
    fig = _new_figure(9.0, 3.6)
    ax_total, ax_terms = fig.subplots(1, 2)
    ax_total.plot(epochs, _column(rows, "loss"), marker=".", label="total")
    ax_total.set_title("Phase I loss")
    ax_terms.plot(epochs, _column(rows, "rec_loss"), marker=".", label="reconstruction (train)")
    val = _column(rows, "val_rec_loss")
    if np.isfinite(val).any():
        ax_terms.plot(epochs, val, marker=".", label="reconstruction (validation)")
    ax_terms.plot(epochs, _column(rows, "kl_prior"), marker=".", label="KL(q || prior)")
    ax_terms.plot(epochs, _column(rows, "kl_dpm"), marker=".", label="KL(q || DPM / N(0,I))")
    ax_terms.set_title("loss terms (unweighted)")
    for ax in (ax_total, ax_terms):
        ax.set_xlabel("epoch")
        values = np.concatenate([line.get_ydata() for line in ax.get_lines()])
        if np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path)


# What the HELIOS paper reports for its kitchen DPM (../shared/REFERENCE_NOTES.md): up to ~12
# components early in Phase I, settling at 6-8 by the end.
PAPER_EARLY_MAX_CLUSTERS = 12
PAPER_FINAL_CLUSTERS = (6, 8)


def mark_paper_cluster_counts(ax: Any) -> None:
    """Draw the paper's reported DPM counts on a clusters-per-epoch axis: the 6-8 band it settles in, the ~12 early peak."""
    low, high = PAPER_FINAL_CLUSTERS
    ax.axhspan(low - 0.5, high + 0.5, color="tab:green", alpha=0.12, label=f"paper: settles at {low}-{high}")
    ax.axhline(PAPER_EARLY_MAX_CLUSTERS, color="tab:gray", linestyle="--", linewidth=1,
               label=f"paper: up to ~{PAPER_EARLY_MAX_CLUSTERS} early")  # fmt: skip


def plot_num_clusters(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """DPM components per epoch (refit epochs marked), beside the counts the paper reports."""
    epochs = _column(rows, "epoch")
    clusters = _column(rows, "num_clusters")
    refit = _column(rows, "dpm_refit") > 0
    fig = _new_figure()
    ax = fig.subplots()
    mark_paper_cluster_counts(ax)
    ax.step(epochs, clusters, where="post", label="components")
    if refit.any():
        ax.plot(epochs[refit], clusters[refit], "o", markersize=4, label="refit")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("epoch")
    ax.set_ylabel("number of clusters")
    ax.set_title("DPM components over pretraining")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_latent_tsne(
    latents: np.ndarray,
    labels: np.ndarray,
    path: str | os.PathLike,
    seed: int = 0,
    title: str = "skill latents (t-SNE), coloured by DPM component",
) -> Path:
    """A 2-D t-SNE of latent samples (N, nz), coloured by their component ``labels``."""
    from sklearn.manifold import TSNE

    latents = np.asarray(latents, dtype=np.float64)
    labels = np.asarray(labels)
    n = len(latents)
    if n >= 4:
        perplexity = float(min(30.0, (n - 1) / 3.0))
        embedded = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(latents)
    else:  # t-SNE needs a few points; show the first two latent dims instead
        embedded = np.pad(latents, ((0, 0), (0, max(0, 2 - latents.shape[1]))))[:, :2]
    fig = _new_figure(5.5, 5.0)
    ax = fig.subplots()
    components = np.unique(labels)
    cmap = _colormap(len(components))
    for i, k in enumerate(components):
        mask = labels == k
        ax.scatter(embedded[mask, 0], embedded[mask, 1], s=4, color=cmap(i), label=f"{k} ({mask.sum()})")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    if len(components) <= 20:
        ax.legend(fontsize=6, markerscale=3, title="component", title_fontsize=7)
    return _save(fig, path)


def _colormap(n: int) -> Any:
    from matplotlib import colormaps

    return colormaps["tab10" if n <= 10 else "tab20" if n <= 20 else "turbo"].resampled(max(n, 1))
