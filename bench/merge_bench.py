"""Merge benchmark folders of the same settings (other methods or seeds) into one, for one report.

Seeds run in separate ``helios-sb3 bench`` calls (seed 0 first, seeds 1-2 later) share every
setting but ``methods``, ``seeds`` and the priors of the methods each call ran. This checks that
(the same dataset, budget, env, evaluation grid and hyperparameters; a prior given twice is the
same file, by content), writes the merged ``bench.yml`` into ``DST`` and links every run folder
(``runs/<method>/seed_<k>``), its log and the ``phase1/`` files there, so that
``helios-sb3 bench --out DST --report-only`` (or ``bench/publish_learning.py DST ...``) reports
them together. Refused, before anything is written: a run found in two sources, and a source
whose bench pretrained a prior itself (``SRC/priors/``: merge only benches given the same prior
files, ``--prior-<name>``, so that every run provably used the same one).

The links are absolute: moving a source breaks them. ``DST`` is for reports only: ``helios-sb3
bench --out DST`` without ``--report-only`` would train into the sources through the links.

    python bench/merge_bench.py runs/bench280_helios_e100 runs/bench280_spirl_e100 runs/bench280_e100_seeds12 \
        --out runs/bench280_e100_3seeds
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import Any

from sb3_helios.benchmark import read_settings, write_settings

#: bench.yml keys that may differ between the merged folders (they are merged); every other key must match.
MERGED = ("methods", "seeds", "priors", "hyperparams")


def digest(path: str) -> str:
    if not Path(path).is_file():
        raise SystemExit(f"error: prior {path} is missing; merge folders whose given priors are still on disk")
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def merge_settings(settings: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """One bench.yml from several; SystemExit naming the first setting that differs."""
    first = settings[0]
    for name, other in zip(names[1:], settings[1:]):
        for key in sorted(set(first) | set(other)):
            if key not in MERGED and first.get(key) != other.get(key):
                raise SystemExit(
                    f"error: {name} has {key}={other.get(key)!r}, {names[0]} {first.get(key)!r}: not one benchmark"
                )
    merged = dict(first)
    merged["methods"] = list(dict.fromkeys(m for s in settings for m in s["methods"]))
    merged["seeds"] = sorted({int(k) for s in settings for k in s["seeds"]})
    priors: dict[str, str] = {}
    hyperparams: dict[str, Any] = {}
    for name, s in zip(names, settings):
        for prior, path in (s.get("priors") or {}).items():
            if prior in priors and priors[prior] != path and digest(priors[prior]) != digest(path):
                raise SystemExit(
                    f"error: {name} gives prior {prior} as {path}, another folder {priors[prior]}: not the same file"
                )
            priors.setdefault(prior, path)
        for method, params in (s.get("hyperparams") or {}).items():
            if method in hyperparams and hyperparams[method] != params:
                raise SystemExit(f"error: {name} runs {method} with {params!r}, another folder with {hyperparams[method]!r}")
            hyperparams[method] = params
    merged["priors"], merged["hyperparams"] = priors, hyperparams
    return merged


def planned_links(sources: list[Path]) -> dict[Path, Path]:
    """{path inside DST: the source path it links to}; SystemExit on a run or log found in two sources."""
    links: dict[Path, Path] = {}
    for source in sources:
        for pattern in ("runs/*/seed_*", "logs/*.log"):
            for path in sorted(source.glob(pattern)):
                rel = path.relative_to(source)
                if rel in links:
                    raise SystemExit(f"error: {rel} is in {links[rel].parents[len(rel.parts) - 1]} and {source}; "
                                     "merge folders of different runs")  # fmt: skip
                links[rel] = path
        for path in sorted(source.glob("phase1/*")):
            links.setdefault(path.relative_to(source), path)  # the same given priors: any source's copy
    return links


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", nargs="+", type=Path, help="bench folders (each with its bench.yml)")
    parser.add_argument("--out", type=Path, required=True, help="the merged folder (must not exist)")
    args = parser.parse_args(argv)
    if args.out.exists():
        raise SystemExit(f"error: {args.out} exists; give a new folder")
    missing = [str(s) for s in args.sources if not (s / "bench.yml").is_file()]
    if missing:
        raise SystemExit(f"error: no bench.yml in {', '.join(missing)}; give helios-sb3 bench output folders")
    trained = [str(s) for s in args.sources if any(p.is_dir() for p in (s / "priors").glob("*"))]
    if trained:
        raise SystemExit(f"error: {', '.join(trained)} pretrained its own prior(s) (priors/); merge only benches given "
                         "the same prior files (--prior-<name>)")  # fmt: skip
    settings = [read_settings(s) for s in args.sources]  # their paths absolute, whichever folder recorded them
    merged = merge_settings(settings, [str(s) for s in args.sources])
    links = planned_links(args.sources)
    args.out.mkdir(parents=True)
    write_settings(args.out, merged, record_folder=False)  # its paths relative to DST (a published folder: no written_in)
    for rel, src in links.items():
        (args.out / rel).parent.mkdir(parents=True, exist_ok=True)
        (args.out / rel).symlink_to(src.resolve(), target_is_directory=src.is_dir())
    runs = sorted(str(p.relative_to(args.out / "runs")) for p in args.out.glob("runs/*/seed_*"))
    print(f"merged {len(args.sources)} folders into {args.out}: {', '.join(runs)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
