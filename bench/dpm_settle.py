"""Benchmark: does the DPM's component count settle on unchanged data?

Two synthetic cases, each for the current DPM ("new") and for the DPM of a git revision
("old", default ``OLD_REV``: the rules before the settling work, loaded with ``git show`` so the
library keeps no legacy switch):

* clustered: 9 well-separated, unequal diagonal Gaussians in 12-D (weights 0.25 .. 0.04),
  cold fit on 60k and on 600k points: count, ARI, time;
* unclustered: smooth data with no clusters (half on a closed curve, half on a curved sheet,
  embedded in 10-D, noise 0.03), 100k and 600k points: a cold fit (sF 0.1) then 10 warm
  refits (sF 0.01, as pretraining does) each on a fresh i.i.d. draw: count per refit.

Both use the pretraining call (gamma0 5, sF 0.1 then 0.01, 2 laps, min_birth_atoms 800,
random_state 0, other arguments at their defaults). bnpy's numbers are quoted from the settling work's notes.

    nice python bench/dpm_settle.py [--quick] [--old-rev REV]

Writes ``bench/results/dpm_settle.md`` and ``.json`` (``_quick`` with --quick).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score

from sb3_helios.common.io import atomic_write_text
from sb3_helios.skills.dpm import DirichletProcessMixture

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
# The DPM before the settling work (the last commit that changed dpm.py before it): the "old" rules.
OLD_REV = "f262bc4"
WEIGHTS = np.array([0.25, 0.18, 0.14, 0.11, 0.09, 0.08, 0.06, 0.05, 0.04])
BNPY = {  # from the settling work's notes (bnpy memoVB as HELIOS calls it); not run here
    ("clustered", 60_000): "5 comps, ARI 0.88",
    ("clustered", 600_000): "20 comps, ARI 0.82, 50 s",
    ("unclustered", 100_000): "5, then 5 on every one of 10 refits",
    ("unclustered", 600_000): "30, then 29, 29, 29",
}


def load_dpm_class(rev: str) -> type:
    """DirichletProcessMixture as of git revision ``rev`` (a throw-away module)."""
    src = subprocess.run(
        ["git", "show", f"{rev}:sb3_helios/skills/dpm.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / f"dpm_{rev.replace('/', '_')}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module.DirichletProcessMixture


def clustered(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """9 well-separated unequal clusters in 12-D (fixed layout, fresh samples per seed)."""
    layout = np.random.default_rng(2024)
    means = layout.normal(0.0, 3.0, (len(WEIGHTS), 12))
    stds = layout.uniform(0.1, 0.3, (len(WEIGHTS), 12))
    rng = np.random.default_rng(seed)
    y = rng.choice(len(WEIGHTS), n, p=WEIGHTS / WEIGHTS.sum())
    return means[y] + stds[y] * rng.normal(size=(n, 12)), y


def curve_and_sheet(n: int, seed: int) -> np.ndarray:
    """No clusters: half on a closed curve, half on a curved 2-D sheet, in 10-D, noise 0.03."""
    layout = np.random.default_rng(77)
    A = layout.normal(0, 1, (6, 10)) / np.sqrt(6)
    B = layout.normal(0, 1, (6, 10)) / np.sqrt(6)
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, n // 2)
    fc = np.stack(
        [
            np.cos(2 * np.pi * t),
            np.sin(2 * np.pi * t),
            np.cos(4 * np.pi * t),
            np.sin(4 * np.pi * t),
            2 * t - 1,
            (2 * t - 1) ** 2,
        ],
        1,
    )
    u, v = rng.uniform(-1, 1, (2, n - n // 2))
    fs = np.stack([u, v, u * v, np.sin(np.pi * u), np.cos(np.pi * v), u * u - v], 1)
    X = np.concatenate([fc @ A, fs @ B + 0.5], 0) + 0.03 * rng.normal(size=(n, 10))
    return X[rng.permutation(n)]


def make(cls: type, **extra):
    return cls(gamma0=5.0, sF=0.1, n_laps=2, min_birth_atoms=800, random_state=0, **extra)


def run_clustered(cls: type, n: int) -> dict:
    X, y = clustered(n, seed=1)
    t = time.perf_counter()
    model = make(cls).fit(X)
    return {
        "components": int(model.n_components_),
        "time_s": time.perf_counter() - t,
        "ari": float(adjusted_rand_score(y, model.predict(X))),
    }


def run_unclustered(cls: type, n: int, refits: int) -> dict:
    t = time.perf_counter()
    model = make(cls).fit(curve_and_sheet(n, seed=0))
    counts, times = [int(model.n_components_)], [time.perf_counter() - t]
    model.set_params(sF=0.01)
    for r in range(refits):
        t = time.perf_counter()
        model.partial_fit(curve_and_sheet(n, seed=r + 1))
        counts.append(int(model.n_components_))
        times.append(time.perf_counter() - t)
    return {"counts": counts, "times_s": times, "used_w>1%": int((model.weights_ > 0.01).sum())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10x smaller data, 3 refits")
    parser.add_argument("--old-rev", default=OLD_REV, help="git revision of the old DPM")
    parser.add_argument("--refits", type=int, default=10)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    scale, refits = (10, 3) if args.quick else (1, args.refits)
    versions = {"old": load_dpm_class(args.old_rev), "new": DirichletProcessMixture}
    margin = DirichletProcessMixture().component_margin
    rows = []
    for n in (60_000 // scale, 600_000 // scale):
        for name, cls in versions.items():
            r = run_clustered(cls, n)
            rows.append({"case": "clustered", "n": n, "dpm": name, **r})
            print(f"clustered n={n} {name}: K={r['components']} ARI={r['ari']:.3f} {r['time_s']:.1f} s", flush=True)
    for n in (100_000 // scale, 600_000 // scale):
        for name, cls in versions.items():
            r = run_unclustered(cls, n, refits)
            rows.append({"case": "unclustered", "n": n, "dpm": name, **r})
            print(
                f"unclustered n={n} {name}: counts {r['counts']} refit s {np.round(r['times_s'][1:], 1).tolist()}", flush=True
            )

    command = (
        "nice python bench/dpm_settle.py"
        + (" --quick" if args.quick else "")
        + (f" --old-rev {args.old_rev}" if args.old_rev != OLD_REV else "")
    )
    old_desc = subprocess.run(
        ["git", "log", "-1", "--format=%h %s", args.old_rev], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    lines = [
        "# DPM count settling: old vs new rules on synthetic data",
        "",
        f"Python {platform.python_version()}, numpy {np.__version__}; 2 CPU cores shared with "
        "other jobs (timings are noisy, old and new ran back to back; 1-min load average at "
        f"the end: {os.getloadavg()[0]:.1f}).",
        f"`old` = `sb3_helios/skills/dpm.py` at `{old_desc}` (moves accepted on any ELBO "
        f"gain); `new` = this tree (`component_margin={margin}`: every extra component must "
        "raise the ELBO by that many nats per datum; births, merges and deletes use the same "
        "rule). Both called like pretraining: gamma0 5, sF 0.1 for the cold fit then 0.01, "
        "2 laps, min_birth_atoms 800, max_components 50 (default), random_state 0. bnpy "
        "numbers are quoted from the issue, not run here.",
        "",
        "## Clustered: 9 well-separated unequal Gaussians, 12-D (weights 0.25 .. 0.04)",
        "",
        "| n | bnpy (from the issue) | old: K | old: ARI | old: time (s) | new: K | new: ARI | new: time (s) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for n in (60_000 // scale, 600_000 // scale):
        o, w = (next(r for r in rows if r["case"] == "clustered" and r["n"] == n and r["dpm"] == v) for v in ("old", "new"))
        lines.append(
            f"| {n:,} | {BNPY.get(('clustered', n), '-')} | {o['components']} | "
            f"{o['ari']:.3f} | {o['time_s']:.1f} | {w['components']} | "
            f"{w['ari']:.3f} | {w['time_s']:.1f} |"
        )
    lines += [
        "",
        "## Unclustered: curve + sheet in 10-D; cold fit, then warm refits on fresh draws",
        "",
        f"Count after the cold fit, then after each of {refits} warm refits; `used` = "
        "components with weight > 1 % after the last refit; time = mean warm-refit seconds.",
        "",
        "| n | dpm | counts (cold, refit 1, 2, ...) | used | cold fit (s) | warm refit (s) |",
        "|---:|---|---|---:|---:|---:|",
    ]
    for n in (100_000 // scale, 600_000 // scale):
        lines.append(f"| {n:,} | bnpy (from the issue) | {BNPY.get(('unclustered', n), '-')} | | | |")
        for v in ("old", "new"):
            r = next(r for r in rows if r["case"] == "unclustered" and r["n"] == n and r["dpm"] == v)
            lines.append(
                f"| {n:,} | {v} | {', '.join(map(str, r['counts']))} | "
                f"{r['used_w>1%']} | {r['times_s'][0]:.1f} | "
                f"{np.mean(r['times_s'][1:]):.1f} |"
            )
    lines += ["", f"Command: `{command}`", ""]
    text = "\n".join(lines)
    print("\n" + text)
    suffix = "_quick" if args.quick else ""
    atomic_write_text(text, args.out / f"dpm_settle{suffix}.md")
    atomic_write_text(
        json.dumps({"command": command, "old_rev": old_desc, "component_margin": margin, "rows": rows}, indent=2),
        args.out / f"dpm_settle{suffix}.json",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
