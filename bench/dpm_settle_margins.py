"""The synthetic settle check of ``bench/dpm_settle.py`` at other component margins.

For each ``--settings MARGIN[:MERGE_MARGIN]`` (MERGE_MARGIN omitted: the same as MARGIN), the
clustered 12-D case at 60 k points (count, ARI) and the unclustered curve + sheet at 100 k
(count after the cold fit, then after each of ``--refits`` warm refits on fresh draws), with
the data and DPM settings of ``dpm_settle.py``. Writes ``bench/results/dpm_settle_margins.md``.

    OMP_NUM_THREADS=1 python bench/dpm_settle_margins.py --settings 0.3 0.1 0.1:0 0.07 0.05
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import dpm_settle  # noqa: E402  (the data and the runs of the main settle benchmark)

from sb3_helios import DirichletProcessMixture  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", default=["0.3", "0.1", "0.1:0", "0.07", "0.05"])
    parser.add_argument("--refits", type=int, default=6)
    parser.add_argument("--out", type=Path, default=dpm_settle.RESULTS / "dpm_settle_margins.md")
    args = parser.parse_args()
    lines = [
        "# DPM settling at other component margins",
        "",
        "Data and DPM settings as `bench/dpm_settle.py` (gamma0 5, sF 0.1 then 0.01, 2 laps, "
        "min_birth_atoms 800, cap 50). `merge` = merge_margin (nats per datum a merge or delete may lose).",
        "",
        "| margin | merge | clustered 60 k: K | ARI | curve + sheet 100 k: cold, then warm refits |",
        "|---:|---:|---:|---:|---|",
    ]
    start = time.time()
    for item in args.settings:
        margin, _, merge = item.partition(":")
        cls = functools.partial(
            DirichletProcessMixture, component_margin=float(margin), merge_margin=float(merge) if merge else None
        )
        clustered = dpm_settle.run_clustered(cls, 60_000)
        counts = dpm_settle.run_unclustered(cls, 100_000, args.refits)["counts"]
        lines.append(
            f"| {float(margin):g} | {merge or margin} | {clustered['components']} | {clustered['ari']:.3f} | "
            + ", ".join(map(str, counts))
            + " |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        f"Wall {time.time() - start:.0f} s (2 shared cores). Command: "
        f"`OMP_NUM_THREADS=1 python bench/dpm_settle_margins.py --settings {' '.join(args.settings)} --refits {args.refits}`",
        "",
    ]
    atomic_write_text("\n".join(lines), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
