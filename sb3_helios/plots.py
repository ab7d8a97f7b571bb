"""Every figure the CLI writes (PNG, Agg canvas, atomic writes): Phase I (``pretrain``), skill usage, snapshot strips and skill galleries (``evaluate``), the benchmark report (``bench``).

Figures are drawn on a bare ``matplotlib.figure.Figure`` with the Agg canvas, so importing
this module never changes the caller's pyplot backend. The functions take plain data (rows,
counts, arrays); what to plot is the caller's, so this module imports nothing of the project
but its atomic writes (Phase I knows nothing of SB3).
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


def _figure_row(width: float, height: float, ncols: int) -> tuple[Any, np.ndarray]:
    """A figure of ``ncols`` axes in a row (``axes[0, i]``), laid out by ``tight_layout`` when saved (the report's figures)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, ncols, squeeze=False)


def _save(fig: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """Save ``fig`` atomically, in the format of ``path``'s suffix (PNG without one)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig_kwargs)
    return Path(path)


def _save_tight(fig: Any, path: str | os.PathLike) -> Path:
    """The report's figures: ``tight_layout``, 120 dpi."""
    fig.tight_layout()
    return _save(fig, path, dpi=120)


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


# What the HELIOS paper reports for its kitchen DPM (docs/reference.md): up to ~12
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


# --------------------------------------------------------------------------- Phase II: evaluate
def plot_skill_usage(
    counts: Sequence[int],
    path: str | os.PathLike,
    title: str = "Skills chosen, by DPM component",
) -> Path:
    """Save a pie chart of ``counts[k]`` = skills assigned to DPM component k; returns the path.

    Components never chosen get no wedge but are listed in the legend, so the chart still
    shows how many clusters the prior offered.
    """
    from matplotlib import colormaps
    from matplotlib.patches import Patch

    counts_arr = np.asarray(counts, dtype=np.int64)
    total = int(counts_arr.sum())
    used = np.flatnonzero(counts_arr)
    colours = colormaps["tab20"](np.arange(len(counts_arr)) % 20)
    fig = _new_figure(6.0, 4.5)
    ax = fig.subplots()
    if total > 0:
        ax.pie(
            counts_arr[used], colors=colours[used], startangle=90, counterclock=False,
            autopct=lambda pct: f"{pct:.0f}%" if pct >= 3 else "",
            wedgeprops={"linewidth": 1, "edgecolor": "white"},
        )  # fmt: skip
    else:
        ax.text(0.5, 0.5, "no skills recorded", ha="center", va="center", transform=ax.transAxes)
    ax.set_aspect("equal")
    labels = [f"component {k}: {c} ({100 * c / max(total, 1):.1f}%)" for k, c in enumerate(counts_arr)]
    handles = [Patch(color=colours[k]) for k in range(len(counts_arr))]
    ax.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    ax.set_title(f"{title}\n({total} skills)")
    return _save(fig, path, dpi=120, bbox_inches="tight")


def _frame_inches(frame: np.ndarray) -> tuple[float, float]:
    """A panel's size for ``frame``: one figure pixel per frame pixel at 100 dpi, the longer side kept within 120-320."""
    height, width = frame.shape[:2]
    longer = max(width, height, 1)
    scale = min(max(longer, 120), 320) / longer
    return width * scale / 100.0, height * scale / 100.0


def _show_frame(ax: Any, frame: np.ndarray) -> None:
    ax.imshow(frame, interpolation="antialiased")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)


def plot_snapshot_strip(
    frames: Sequence[np.ndarray], steps: Sequence[int], path: str | os.PathLike, title: str | None = None
) -> Path:
    """Save rendered ``frames`` side by side in one PNG, each captioned with its env step (an episode at a glance)."""
    if not frames:
        raise ValueError("no frames for a snapshot strip")
    w, h = _frame_inches(frames[0])
    fig = _new_figure(w * len(frames), h + 0.35 + (0.3 if title else 0.0))
    axes = np.atleast_1d(fig.subplots(1, len(frames)))
    for ax, frame, step in zip(axes, frames, steps):
        _show_frame(ax, frame)
        ax.set_title(f"step {int(step)}", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path, dpi=100)


def plot_skill_gallery(
    rows: Sequence[Sequence[np.ndarray]],
    labels: Sequence[str],
    steps: Sequence[Sequence[int]],
    path: str | os.PathLike,
    title: str | None = None,
) -> Path:
    """Save one row of frames per skill (a DPM component's decoded mean latent), each row labelled; returns the path."""
    if not rows or not rows[0]:
        raise ValueError("no frames for a skill gallery")
    n_cols = max(len(r) for r in rows)
    w, h = _frame_inches(rows[0][0])
    fig = _new_figure(w * n_cols + 1.3, (h + 0.25) * len(rows) + (0.4 if title else 0.0))
    axes = np.asarray(fig.subplots(len(rows), n_cols, squeeze=False))
    for i, (frames, label, row_steps) in enumerate(zip(rows, labels, steps)):
        for j in range(n_cols):
            ax = axes[i, j]
            if j >= len(frames):
                ax.set_axis_off()
                continue
            _show_frame(ax, frames[j])
            if i == 0 or list(row_steps) != list(steps[0]):  # the columns' steps, once where the rows agree
                ax.set_title(f"step {int(row_steps[j])}", fontsize=8)
        axes[i, 0].set_ylabel(label, fontsize=9, rotation=0, ha="right", va="center", labelpad=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path, dpi=100)


# --------------------------------------------------------------------------- the benchmark report
def curves(rows: Sequence[Mapping[str, Any]], method: str, mode: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean over seeds, std over seeds) of ``key`` for one method and mode of the benchmark's rows."""
    by_step: dict[int, list[float]] = {}
    for row in rows:
        if row["method"] == method and row["mode"] == mode:
            by_step.setdefault(int(row["env_steps"]), []).append(float(row[key]))
    steps = np.array(sorted(by_step), dtype=np.int64)
    values = [by_step[s] for s in steps]
    return steps, np.array([np.mean(v) for v in values]), np.array([np.std(v) for v in values])


def plot_learning_curves(rows: Sequence[Mapping[str, Any]], path: Path, panels: Sequence[tuple[str, str, float]],
                         modes: Sequence[str], colours: Mapping[str, str]) -> Path:  # fmt: skip
    """Mean +- std over seeds against env steps, one colour per method; the first mode solid, the second dashed.

    :param rows: the benchmark's evaluation rows (``method``, ``mode``, ``env_steps``, ``mean_subtasks``, ``success_rate``).
    :param panels: ``(row key, y label, top of the axis)`` per panel, side by side (the kitchen: subtasks of 4, success rate).
    :param modes: the policies, deterministic first.
    """
    fig, axes = _figure_row(max(8.0, 5.5 * len(panels)), 4.2, len(panels))  # the title fits one panel too
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for ax, (key, label, top) in zip(axes[0], panels):
        for method in methods:
            for mode, style in zip(modes, ("-", "--")):
                steps, mean, std = curves(rows, method, mode, key)
                if not len(steps):
                    continue
                colour = colours.get(method, "k")
                ax.plot(steps, mean, style, color=colour, marker="." if len(steps) < 30 else None,
                        label=f"{method} ({mode})")  # fmt: skip
                ax.fill_between(
                    steps,
                    np.clip(mean - std, 0, top),
                    np.clip(mean + std, 0, top),
                    color=colour,
                    alpha=0.12 if mode == modes[0] else 0.06,
                )
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if not rows:
        axes[0, 0].text(0.5, 0.5, "no finished run yet", ha="center", va="center", transform=axes[0, 0].transAxes)
    else:
        axes[0, -1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False, handlelength=3.5)
    fig.suptitle("Learning curves: mean ± std over seeds (solid: deterministic, dashed: stochastic)", fontsize=10)
    return _save_tight(fig, path)


def plot_performance_profiles(panels: Sequence[tuple[str, Mapping[str, np.ndarray], Mapping[str, np.ndarray]]],
                              taus: np.ndarray, n_tasks: int, colours: Mapping[str, Any], path: Path,
                              xlabel: str | None = None) -> Path:  # fmt: skip
    """One panel per policy of :func:`sb3_helios.benchmark.stats.performance_profiles`, drawn with ``rliable.plot_utils``.

    :param panels: ``(title, profiles, cis)`` per panel.
    :param xlabel: the score's axis label (default: subtasks completed of ``n_tasks``).
    """
    fig, axes = _figure_row(11.0, 4.0, len(panels))
    xlabel = r"subtasks completed $\tau$ (of " + str(n_tasks) + ")" if xlabel is None else xlabel
    for ax, (title, profiles, cis) in zip(axes[0], panels):
        _draw_performance_profiles(ax, profiles, cis, taus, n_tasks, colours, title, xlabel)
    fig.suptitle("Performance profiles: each seed's last point, 95 % stratified-bootstrap bands (rliable)", fontsize=10)
    return _save_tight(fig, path)


def _draw_performance_profiles(ax: Any, profiles: Mapping[str, np.ndarray], cis: Mapping[str, np.ndarray],
                               taus: np.ndarray, n_tasks: int, colours: Mapping[str, Any], title: str,
                               xlabel: str) -> Any:  # fmt: skip
    """Draw profiles on ``ax`` with ``rliable.plot_utils`` (a note on an empty axis)."""
    if not profiles:
        ax.text(0.5, 0.5, "no finished run yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title, fontsize=10)
        return ax
    from rliable import plot_utils

    plot_utils.plot_performance_profiles(
        dict(profiles),
        taus,
        performance_profile_cis=dict(cis),
        ax=ax,
        colors={k: colours.get(k, "k") for k in profiles},
        xticks=list(range(n_tasks + 1)),
        xlabel=xlabel,
        ylabel=r"fraction of runs with score $> \tau$",
        labelsize="medium",
        ticklabelsize="medium",
        wrect=5,
        hrect=5,
    )
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper right", frameon=False)
    return ax


def plot_phase1(facts: Sequence[Any], path: Path, paper: bool = True) -> Path:
    """The paper's Fig. 3 for each prior: skill-model loss, flat-prior NLL and DPM clusters per epoch.

    :param facts: one per prior, with ``name``, ``kind`` (``"skill"`` or ``"flat"``), ``dpm`` (whether its clusters
        are drawn) and ``metrics`` (its rows per epoch; :class:`sb3_helios.benchmark.report.PriorFacts`).
    :param paper: mark the DPM counts the paper reports (its domain's priors only).
    """
    fig, axes = _figure_row(13.0, 3.8, 3)
    ax_loss, ax_nll, ax_k = axes[0]
    for f in facts:
        if not f.metrics:
            continue
        epochs = [r.get("epoch", i) for i, r in enumerate(f.metrics)]
        if f.kind == "flat":
            ax_nll.plot(epochs, [float(r["nll"]) for r in f.metrics], marker=".", label="train")
            val = [float(r.get("val_nll", math.nan)) for r in f.metrics]
            if np.isfinite(val).any():
                ax_nll.plot(epochs, val, marker=".", label="validation")
            continue
        ax_loss.plot(epochs, [float(r["loss"]) for r in f.metrics], marker=".", label=f.name)
        if f.dpm and "num_clusters" in f.metrics[0]:  # a prior without a DPM (SPIRL's) is one Gaussian
            ax_k.plot(epochs, [int(r["num_clusters"]) for r in f.metrics], marker=".", drawstyle="steps-post", label=f.name)
    ax_loss.set_title("skill models: Phase I loss")
    ax_nll.set_title("flat action prior: NLL per step")
    ax_k.set_title("DPM clusters")
    if ax_k.get_lines():
        if paper:  # beside the counts the paper reports
            mark_paper_cluster_counts(ax_k)
        ax_k.set_ylim(bottom=0)
    for ax in (ax_loss, ax_nll, ax_k):
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not in this benchmark", ha="center", va="center", transform=ax.transAxes)
    return _save_tight(fig, path)
