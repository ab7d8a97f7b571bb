"""One method's learning curves from two bench folders, side by side: per budget and by each seed's late mean.

For one-change-at-a-time studies (a setting on or off, e.g. ``--overlap``): the runs of
``--method`` in folder A against those in folder B, the mean over seeds at each common budget
and the difference with its 95 % Welch interval over seeds (``sb3_helios.benchmark.stats``, as the
benchmark report compares helios with spirl), then the same for each seed's mean over its last
``--late`` points. Writes markdown to stdout (and ``--out``).

    python bench/compare_curves.py runs/bench280_e100_3seeds runs/bench280_e100_overlap --method helios \
        --labels exact overlap --out bench/results/overlap_300k.md
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from sb3_helios.benchmark import read_rows
from sb3_helios.benchmark.evaluations import MODES
from sb3_helios.benchmark.stats import gap_table, late_gap, method_gaps
from sb3_helios.common.io import atomic_write_text


def runs_of(folder: Path, method: str, label: str) -> list[dict]:
    """Every evaluation row of ``method``'s runs in a bench folder, relabelled ``label``."""
    paths = sorted(folder.glob(f"runs/{method}/seed_*/evaluations.csv"))
    if not paths:
        raise SystemExit(f"error: no {method} runs in {folder} (runs/{method}/seed_*/evaluations.csv)")
    return [dict(row, method=label) for path in paths for row in read_rows(path)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path, help="bench folder A")
    parser.add_argument("second", type=Path, help="bench folder B")
    parser.add_argument("--method", required=True, help="the method compared (its runs in both folders)")
    parser.add_argument("--labels", nargs=2, default=["A", "B"], metavar=("A", "B"), help="names of the two sides")
    parser.add_argument("--late", type=int, default=5, help="points in each seed's late mean (default 5)")
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = parser.parse_args(argv)
    a, b = args.labels
    rows = runs_of(args.first, args.method, a) + runs_of(args.second, args.method, b)
    seeds = {label: sorted({r["seed"] for r in rows if r["method"] == label}) for label in (a, b)}
    lines = [f"# {args.method}: {a} (`{args.first}`, seeds {seeds[a]}) against {b} (`{args.second}`, seeds {seeds[b]})", ""]
    lines += [
        "Mean subtasks over seeds at each common budget, and the difference with its 95 % Welch interval over seeds:",
        "",
    ]
    lines += gap_table([g for mode in reversed(MODES) for g in method_gaps(rows, a, b, mode)], a, b)
    lines += ["", f"Each seed scored by its mean over its last {args.late} points:", ""]
    for mode in reversed(MODES):
        gap = late_gap(rows, a, b, mode, args.late)
        if gap is not None:
            lines.append(gap.summary(a, b))
    command = "python bench/compare_curves.py " + " ".join(
        shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:])
    )
    lines += ["", f"Command: `{command.strip()}`", ""]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        atomic_write_text(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
