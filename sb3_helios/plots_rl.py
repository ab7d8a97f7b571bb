"""Phase II figures: how often the agent's skills fall in each DPM component (the paper's skill-ratio pie)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sb3_helios.common.io import atomic_path


def plot_skill_usage(
    counts: Sequence[int],
    path: str | os.PathLike,
    title: str = "Skills chosen, by DPM component",
) -> Path:
    """Save a pie chart of ``counts[k]`` = skills assigned to DPM component k; returns the path.

    Components never chosen get no wedge but are listed in the legend, so the chart still
    shows how many clusters the prior offered.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only; never needs a display
    import matplotlib.pyplot as plt

    counts_arr = np.asarray(counts, dtype=np.int64)
    total = int(counts_arr.sum())
    used = np.flatnonzero(counts_arr)
    colours = plt.get_cmap("tab20")(np.arange(len(counts_arr)) % 20)
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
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
    handles = [plt.matplotlib.patches.Patch(color=colours[k]) for k in range(len(counts_arr))]
    ax.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    ax.set_title(f"{title}\n({total} skills)")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            fig.savefig(handle, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
