"""Compare two refills of an extension without its replay buffer: a new run's warm-up vs the policy.

Reads, for each seed, the evaluation points (``evaluations.csv``) and the training episodes
(``progress.csv``, SB3's 100-episode window of ``rollout/subtasks_mean``) of the same skill run
extended once with ``--refill warmup`` (prior-sampled skills) and once with ``--refill policy``,
both from the same 500 k zip. Writes a markdown table, a CSV of the compared points and a
figure (evaluation points left, training episodes right).

    python bench/refill_compare.py --warmup bench/results/learning_1M --policy bench/results/refill/bench \
        --seeds 1 2 --out bench/results/refill

(bench folders, or their copies made by ``bench/publish_learning.py``).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sb3_helios.benchmark import read_rows, run_dir_of  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402

REFILLS = ("warmup", "policy")


def eval_points(bench: Path, method: str, seed: int, start: int, stop: int, mode: str) -> dict[int, float]:
    """{env steps: mean subtasks} of one run's evaluation points in [start, stop]."""
    rows = read_rows(bench / "runs" / method / f"seed_{seed}" / "evaluations.csv")
    return {int(r["env_steps"]): float(r["mean_subtasks"]) for r in rows
            if r["mode"] == mode and start <= int(r["env_steps"]) <= stop}  # fmt: skip


def training_curve(bench: Path, method: str, seed: int, start: int, stop: int) -> list[tuple[int, float]]:
    """(env steps, subtasks of the last 100 training episodes) from the run's SB3 progress.csv.

    A bench folder has it in the run folder; one published by ``publish_learning.py`` beside evaluations.csv.
    """
    folder = bench / "runs" / method / f"seed_{seed}"
    path = run_dir_of(str(folder), method) / "progress.csv"
    path = path if path.is_file() else folder / "progress.csv"
    points = []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            steps, value = row.get("time/env_steps"), row.get("rollout/subtasks_mean")
            if steps and value and start <= float(steps) <= stop:
                points.append((int(float(steps)), float(value)))
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--warmup", type=Path, required=True, help="bench folder of the --refill warmup extensions")
    parser.add_argument("--policy", type=Path, required=True, help="bench folder of the --refill policy extensions")
    parser.add_argument("--method", default="helios")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--start", type=int, default=500_000, help="env steps where the extension starts")
    parser.add_argument("--stop", type=int, default=625_000)
    parser.add_argument("--mode", default="deterministic")
    parser.add_argument("--out", type=Path, default=Path("bench/results/refill"))
    args = parser.parse_args()
    folders = {"warmup": args.warmup, "policy": args.policy}

    points = {(refill, seed): eval_points(folders[refill], args.method, seed, args.start, args.stop, args.mode)
              for refill in REFILLS for seed in args.seeds}  # fmt: skip
    curves = {(refill, seed): training_curve(folders[refill], args.method, seed, args.start, args.stop)
              for refill in REFILLS for seed in args.seeds}  # fmt: skip
    grid = sorted(set.intersection(*(set(p) for p in points.values())))
    refill_end = args.start + 50_000  # learning_starts of the skill configs: 5 k skills = 50 k env steps

    args.out.mkdir(parents=True, exist_ok=True)
    header = ["refill", "seed", *[f"{s // 1000} k" for s in grid], f"mean after {refill_end // 1000} k",
              f"training episodes {args.start // 1000}-{refill_end // 1000} k"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * 2 + "---:|" * (len(header) - 2)]
    csv_rows = []
    for refill in REFILLS:
        for seed in args.seeds:
            values = [points[refill, seed][s] for s in grid]
            late = [points[refill, seed][s] for s in grid if s > refill_end]
            during = [v for s, v in curves[refill, seed] if s <= refill_end]
            lines.append(
                f"| {refill} | {seed} | "
                + " | ".join(f"{v:.1f}" for v in values)
                + f" | {sum(late) / max(len(late), 1):.2f} | {sum(during) / max(len(during), 1):.2f} |"
            )
            csv_rows += [f"{refill},{seed},{s},{points[refill, seed][s]}" for s in grid]
    text = (
        f"# Refill of an extension without its replay buffer: {args.method}, {args.mode} subtasks of 4\n\n"
        f"Extended from the same {args.start // 1000} k zips; training resumes at about {refill_end // 1000} k env "
        f"steps.\n`warmup`: {args.warmup}; `policy`: {args.policy}.\n\n" + "\n".join(lines) + "\n\n"
        "The last column is the mean of SB3's 100-episode training window over the refill.\n"
    )
    atomic_write_text(text, args.out / "refill.md")
    atomic_write_text("refill,seed,env_steps,mean_subtasks\n" + "\n".join(csv_rows) + "\n", args.out / "refill.csv")

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for refill, colour in zip(REFILLS, ("tab:red", "tab:blue")):
        for seed, style in zip(args.seeds, ("-", "--", ":")):
            xs = sorted(points[refill, seed])
            left.plot(
                [x / 1000 for x in xs],
                [points[refill, seed][x] for x in xs],
                style,
                marker="o",
                color=colour,
                label=f"{refill}, seed {seed}",
            )
            curve = curves[refill, seed]
            right.plot(
                [s / 1000 for s, _ in curve], [v for _, v in curve], style, color=colour, label=f"{refill}, seed {seed}"
            )
    for axis, title in ((left, f"evaluation ({args.mode}, 10 episodes)"), (right, "training episodes (100-episode window)")):
        axis.axvspan(args.start / 1000, refill_end / 1000, color="0.9", label="refill (no updates)")
        axis.set(xlabel="env steps (k)", ylabel="subtasks of 4", title=title, ylim=(0, 4.2))
        axis.legend(fontsize=7)
    fig.tight_layout()
    tmp = args.out / "refill.tmp.png"
    fig.savefig(tmp, dpi=120)
    tmp.replace(args.out / "refill.png")
    print(text)


if __name__ == "__main__":
    main()
