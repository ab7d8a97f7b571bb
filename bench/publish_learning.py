"""Copy a learning-benchmark folder's results into the repository (e.g. ``bench/results/bench280_e100_300k``).

Regenerates the report of ``SRC`` (``helios-sb3 bench --out SRC --report-only``), then copies
what a reader needs and git can hold: the report (results.md, evaluations.csv,
learning_curves.png, bench.yml, phase1/, final_evaluations.csv), each prior (artifact, config, metrics, plots), each
run's evaluations.csv, evaluations.npz, progress.csv and config, the final zip of finished runs of the seeds in
``--zip-seeds`` (13 MB each), and the timestamp, evaluation and replay-buffer lines of every log. Paths to
``SRC`` in the copied text files are rewritten to ``DST``; the records (``bench.yml``, each ``config/args.yml``,
the logs) name files relative to themselves (``bench/portable_records.py``), a given prior outside ``SRC`` where
``--map OLD=NEW`` says its copy lies. Files already in ``DST`` that this does not write (e.g. ``zero_shot/``)
are left as they are.

    python bench/publish_learning.py runs/bench280 bench/results/bench280_e100_300k --zip-seeds 0
    python bench/publish_learning.py ~/helios-runs/bench_mixed_helios bench/results/bench_mixed_helios --map ~/helios-runs=bench/results
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from sb3_helios.benchmark import run_dir_of, run_finished
from sb3_helios.benchmark.final import FINAL_CSV
from sb3_helios.benchmark.settings import UNRECORDED_ENV_ID, read_settings, recorded_env_id
from sb3_helios.cli import main as cli_main
from sb3_helios.common.machine import MACHINE_NAME

sys.path.insert(0, str(Path(__file__).resolve().parent))
from portable_records import parse_map, rebase_log_text, rebase_records  # noqa: E402  (bench/portable_records.py)

REPORT_FILES = ("results.md", "evaluations.csv", "learning_curves.png", "bench.yml")
#: Written when the runs have what they need (per-task arrays, several runs, finished runs' held-out scores).
OPTIONAL_REPORT_FILES = ("task_rates.csv", "performance_profile.png", FINAL_CSV)
PRIOR_FILES = ("skill_model.pt", "flat_prior.pt", "config.yml", "metrics.csv")
LOG_MARKERS = ("===", "[bench]", "No replay buffer", "Loaded replay buffer")  # run stamps, evaluation points, buffers


def copy_text(src: Path, dst: Path, replace: tuple[str, str]) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(src.read_text().replace(*replace))


def copy_file(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, dst)


def publish(src: Path, dst: Path, zip_seeds: set[int], maps: list[tuple[str, str]] | None = None) -> list[Path]:
    """Copy the report, priors, runs and log lines of ``src`` into ``dst``; returns the files written.

    :param maps: ``(OLD, NEW)`` prefixes: where the files under OLD that the records name lie beside ``dst``
        (``SRC`` -> ``DST`` comes first).
    """
    env_id = bench_env_id(src)
    zips = final_zips(src, zip_seeds)  # before any work: a missing zip is refused, not skipped
    if cli_main(["bench", "--out", str(src), "--report-only", "--verbose", "0"]) != 0:
        raise SystemExit(f"the report of {src} could not be made")
    replace = (str(src).rstrip("/") + "/", str(dst).rstrip("/") + "/")
    moves = [(str(src.resolve()), str(dst.resolve())), *(maps or [])]
    written: list[Path] = []

    def text(a: Path, b: Path) -> None:
        if a.name in ("bench.yml", "args.yml"):
            rebase_records(a, b, moves)  # its paths relative to the copy
        else:
            copy_text(a, b, replace)
        written.append(b)

    def binary(a: Path, b: Path) -> None:
        copy_file(a, b)
        written.append(b)

    for name in REPORT_FILES:
        (text if name.endswith((".md", ".csv", ".yml")) else binary)(src / name, dst / name)
    for name in OPTIONAL_REPORT_FILES:
        if (src / name).is_file():
            (text if name.endswith(".csv") else binary)(src / name, dst / name)
    for path in sorted((src / "phase1").glob("*")):
        (text if path.suffix == ".csv" else binary)(path, dst / "phase1" / path.name)
    for prior in sorted(p for p in (src / "priors").glob("*") if p.is_dir()):
        for name in PRIOR_FILES:
            if (prior / name).is_file():
                (binary if name.endswith(".pt") else text)(prior / name, dst / "priors" / prior.name / name)
        for png in sorted((prior / "plots").glob("*.png")):
            binary(png, dst / "priors" / prior.name / "plots" / png.name)
    for folder in sorted((src / "runs").glob("*/seed_*")):
        method, seed = folder.parent.name, int(folder.name.split("_")[1])
        out = dst / "runs" / method / folder.name
        run_dir = run_dir_of(folder, method, env_id)
        if (folder / "evaluations.csv").is_file():
            text(folder / "evaluations.csv", out / "evaluations.csv")
        if (run_dir / "progress.csv").is_file():
            text(run_dir / "progress.csv", out / "progress.csv")
        if (run_dir / "evaluations.npz").is_file():  # the episodes (and tasks) of every point: the report reads it
            binary(run_dir / "evaluations.npz", out / "evaluations.npz")
        for name in ("args.yml", "config.yml", MACHINE_NAME):
            if (run_dir / env_id / name).is_file():
                text(run_dir / env_id / name, out / "config" / name)
        if (method, seed) in zips:
            binary(zips[method, seed], out / f"{env_id}.zip")
    for log in sorted((src / "logs").glob("*.log")):
        lines = [line for line in log.read_text().splitlines() if line.startswith(LOG_MARKERS)]
        (dst / "logs").mkdir(parents=True, exist_ok=True)
        (dst / "logs" / log.name).write_text(rebase_log_text("\n".join(lines) + "\n", dst / "logs" / log.name, moves)[0])
        written.append(dst / "logs" / log.name)
    return written


def bench_env_id(src: Path) -> str:
    """The env the bench folder ``src`` ran on (its ``bench.yml``; one without an env id: the kitchen)."""
    return recorded_env_id(read_settings(src)) or UNRECORDED_ENV_ID


def final_zips(src: Path, seeds: set[int]) -> dict[tuple[str, int], Path]:
    """The final zip of every finished run of ``seeds`` in the bench folder ``src``, by (method, seed).

    Refuses (exit with a message) when a requested seed has no finished run at all, so that a
    report never says zips were published that were not.
    """
    found: dict[tuple[str, int], Path] = {}
    env_id = bench_env_id(src)
    for folder in sorted((src / "runs").glob("*/seed_*")):
        method, seed = folder.parent.name, int(folder.name.split("_")[1])
        run_dir = run_dir_of(folder, method, env_id)
        if seed in seeds and run_finished(run_dir, env_id):
            found[method, seed] = run_dir / f"{env_id}.zip"
    missing = sorted(seeds - {seed for _, seed in found})
    if missing:
        raise SystemExit(
            f"error: no finished run of seed(s) {missing} in {src}; pass --zip-seeds with seeds that finished, or --no-zips"
        )
    return found


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("src", type=Path, help="the bench folder (`helios-sb3 bench --out SRC`)")
    parser.add_argument("dst", type=Path, help="where the results go, e.g. bench/results/bench280_e100_300k")
    zips = parser.add_mutually_exclusive_group()
    # nargs="+": a bare `--zip-seeds` used to mean "no seeds" and silently published no zip.
    zips.add_argument("--zip-seeds", type=int, nargs="+", default=[0], help="seeds whose final zips are copied")
    zips.add_argument("--no-zips", action="store_true", help="copy no final zip")
    parser.add_argument("--map", dest="maps", action="append", type=parse_map, default=[], metavar="OLD=NEW",
                        help="where the files under OLD (a given prior's folder) lie beside DST (repeat)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.no_zips:
        args.zip_seeds = []
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    written = publish(args.src, args.dst, set(args.zip_seeds), args.maps)
    print(f"{len(written)} files written to {args.dst}")


if __name__ == "__main__":
    main()
