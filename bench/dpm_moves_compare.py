"""Compare Phase I runs that differ only in their DPM or epoch settings: clusters and losses.

Each run is a finished ``helios-sb3 pretrain`` folder (``metrics.csv``, ``config.yml``,
``skill_model.pt``). Writes a markdown table (final clusters, how many hold > 1 % of the
mass, final losses; clusters per epoch), a figure (clusters and validation reconstruction
loss against gradient steps, since epoch lengths may differ) and a copy of each run's
metrics and config, so the numbers stay with the settings that made them.

    python bench/dpm_moves_compare.py --out bench/results/dpm_moves \
        benchmark_prior=bench/results/learning_1M/priors/helios strong_moves=runs/pretrain_strong_moves \
        sF_later_0.1=runs/pretrain_sF_later_0.1 refit_on_20k=runs/pretrain_refit_on_20k \
        reference_epochs=runs/pretrain_reference_epochs

(each ``runs/pretrain_<run>`` made by ``helios-sb3 pretrain --config bench/results/dpm_moves/kitchen_<run>.yml``,
``docs/results.md``).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import matplotlib
import numpy as np
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sb3_helios.benchmark import prior_facts  # noqa: E402
from sb3_helios.common.io import atomic_path, atomic_write_text  # noqa: E402
from sb3_helios.skills.pretrain import CONFIG_NAME, METRICS_NAME, MODEL_NAME  # noqa: E402

#: The config entries the table names for each run (what these experiments vary).
SHOWN_SETTINGS = (
    ("optim", "steps_per_epoch"),
    ("dpm", "sF_later"),
    ("dpm", "n_laps"),
    ("dpm", "samples"),
    ("dpm", "windows_per_epoch"),
    ("dpm", "extra_kwargs"),
)
FINAL_COLUMNS = ("rec_loss", "val_rec_loss", "kl_prior", "kl_dpm")


def parse_run(text: str) -> tuple[str, Path]:
    """``label=folder`` -> (label, folder), checked to hold a finished pretraining run."""
    label, sep, folder = text.partition("=")
    if not sep or not label:
        raise SystemExit(f"error: run {text!r} is not label=folder")
    path = Path(folder)
    if not all((path / name).is_file() for name in (METRICS_NAME, CONFIG_NAME, MODEL_NAME)):
        raise SystemExit(
            f"error: {folder!r} lacks metrics.csv, config.yml or skill_model.pt; pass a finished helios-sb3 pretrain --out folder"
        )
    return label, path


def mixture_weights(folder: Path) -> list[float]:
    """The final DPM's mixture weights, from the run's skill_model.pt."""
    from sb3_helios.skills.skill_model import SkillModel

    dpm = SkillModel.load(folder / MODEL_NAME).dpm
    return [] if dpm is None else [float(w) for w in dpm.weights_]


def settings(config: dict, shown=SHOWN_SETTINGS) -> str:
    return ", ".join(f"{key}={config.get(section, {}).get(key)}" for section, key in shown)


def report(runs: dict[str, Path], out: Path) -> str:
    # The benchmark report's reader of a prior's metrics.csv (typed rows, one per epoch).
    metrics = {label: prior_facts(label, str(path / MODEL_NAME), True, ()).metrics for label, path in runs.items()}
    configs = {label: yaml.safe_load((path / CONFIG_NAME).read_text()) for label, path in runs.items()}
    epochs = max(len(rows) for rows in metrics.values())
    lines = ["# Phase I: DPM clusters under different DPM and epoch settings", "",
             "Same data, seed 0 and networks; only the settings named below differ. An epoch is "
             "`optim.steps_per_epoch` gradient steps at batch 128 (null: one pass over the data's steps); "
             "each refit sees the epoch's posterior samples (`dpm.samples: training`) or "
             "`windows_per_epoch` fresh ones (`windows`).", "",
             "| run | settings | epochs | gradient steps | clusters | holding > 1 % of the mass | largest weights | "
             + " | ".join(f"final {c}" for c in FINAL_COLUMNS) + " |",
             "|---|---|---:|---:|---:|---:|---|" + "---:|" * len(FINAL_COLUMNS)]  # fmt: skip
    for label, rows in metrics.items():
        weights = sorted(mixture_weights(runs[label]), reverse=True)
        finals = " | ".join(f"{float(rows[-1][c]):.4g}" for c in FINAL_COLUMNS)
        lines.append(
            f"| {label} | {settings(configs[label])} | {len(rows)} | {sum(int(r['steps']) for r in rows):,} | "
            f"{rows[-1]['num_clusters']} | {sum(w > 0.01 for w in weights)} | "
            f"{', '.join(f'{w:.2f}' for w in weights[:4])} | {finals} |"
        )
    shown = sorted({e for e in range(min(12, epochs))} | set(range(19, epochs, 10)) | {epochs - 1})
    lines += [
        "",
        "DPM clusters after each epoch's refit (epochs 0-11, then every 10th):",
        "",
        "| epoch | " + " | ".join(metrics) + " |",
        "|---:|" + "---:|" * len(metrics),
    ]
    for epoch in shown:
        cells = [str(rows[epoch]["num_clusters"]) if epoch < len(rows) else "" for rows in metrics.values()]
        lines.append(f"| {epoch} | " + " | ".join(cells) + " |")
    lines += ["", "![clusters](dpm_moves.png)", ""]

    fig, (ax_k, ax_rec) = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    for label, rows in metrics.items():
        steps = np.cumsum([int(r["steps"]) for r in rows])
        ax_k.plot(steps, [int(r["num_clusters"]) for r in rows], marker=".", drawstyle="steps-post", label=label)
        ax_rec.plot(steps, [float(r["val_rec_loss"]) for r in rows], marker=".", label=label)
    ax_k.set(title="DPM clusters", xlabel="gradient steps")
    ax_rec.set(title="validation reconstruction loss", xlabel="gradient steps")
    for ax in (ax_k, ax_rec):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "dpm_moves.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    for label, path in runs.items():
        for name in (METRICS_NAME, CONFIG_NAME):
            if (path / name).resolve() != (out / f"{label}_{name}").resolve():
                shutil.copyfile(path / name, out / f"{label}_{name}")
    text = "\n".join(lines)
    atomic_write_text(text, out / "dpm_moves.md")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="label=pretrain folder")
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    args = parser.parse_args()
    print(report(dict(parse_run(r) for r in args.runs), args.out))


if __name__ == "__main__":
    main()
