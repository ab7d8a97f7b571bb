"""Make copied bench or run folders portable: the paths their records hold, rewritten relative to each record.

A bench folder's ``bench.yml``, its runs' ``args.yml`` (train()'s ``<env>/args.yml``, or a published
``config/args.yml``) and its ``logs/*.log`` name files by path. The bench and train record them relative to the
record's folder (``../prior_mixed_helios/skill_model.pt``); older records hold the absolute paths of the machine
that made them (``/root/helios-runs/prior_mixed_helios/skill_model.pt``), which a clone cannot resolve. This
rewrites every path of the records under each FOLDER relative to the record naming it, after ``--map OLD=NEW``
(prefixes, the longest first) has moved it to where its copy now lies. Also rewritten: a path given relative to
the working directory that exists there (a hand-written ``bench.yml``), and a run's ``log_folder``, which becomes
the run folder the record lies in (the ancestor with its last three names, ``runs/<method>/seed_<k>``).
Paths already relative to their record are kept. Prints every change, marking those whose target is missing here,
and the absolute paths no ``--map`` reaches (left as they are).

    python bench/portable_records.py bench/results/bench_mixed_helios --map ~/helios-runs=bench/results

The records of ``bench/results/`` were made portable so (the benches of ``runs/`` published under other names):

    python bench/portable_records.py bench/results --map /work/main=. --map /root/helios-runs=bench/results \
        --map /work/main/runs/prior280_spirl_e100=bench/results/prior_spirl_e100 \
        --map /work/main/runs/prior280_spirl_e53=bench/results/spirl280_e53_300k/prior \
        --map /work/main/runs/bench280_spirl=bench/results/spirl280_300k \
        --map /work/main/runs/bench280_e100_seeds12=bench/results/bench280_e100_300k \
        --map /work/main/runs/bench_v2=bench/results/refill/bench

:func:`rebase_records` copies a run's or a bench's records from one folder to another the same way
(``bench/publish_learning.py``).
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_helios.benchmark import SETTINGS_NAME, write_settings
from sb3_helios.benchmark.settings import PATH_SETTINGS
from sb3_helios.common.io import WRITTEN_IN_KEY, record_path, resolve_recorded
from sb3_helios.priors import shipped_prior
from sb3_helios.train import read_yaml
from sb3_helios.training.run_folders import RUN_ARGS_PATHS, write_run_args

Maps = Sequence[tuple[str, str]]
#: An absolute path in a log line: from a ``/`` that follows no name character, to the next blank or quote.
_ABSOLUTE = re.compile(r"(?<![\w.~/-])/[A-Za-z][^\s`'\"<>|]*")


@dataclass
class Change:
    """One path of one record: what it was, what it is now, whether its target exists here."""

    file: Path
    key: str
    old: str
    new: str
    exists: bool
    mapped: bool = True  # False: an absolute path no --map reaches, left as it is


def parse_map(text: str) -> tuple[str, str]:
    """``OLD=NEW``: OLD as written (``~`` expanded), NEW absolute (relative to the working directory)."""
    old, sep, new = text.partition("=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"--map expects OLD=NEW prefixes; got {text!r}")
    return os.path.expanduser(old).rstrip("/") or "/", os.path.abspath(os.path.expanduser(new))


def mapped(path: str, maps: Maps) -> str | None:
    """``path`` with the longest OLD prefix of ``maps`` (whole names) replaced by its NEW; None if none applies."""
    for old, new in sorted(maps, key=lambda pair: -len(pair[0])):
        if path == old or path.startswith(old.rstrip("/") + "/"):
            return os.path.normpath(new + path[len(old) :])
    return None


def _run_folder_of(value: str, record: Path) -> str | None:
    """The ancestor of ``record`` that ends with ``value``'s last three names (a run's ``runs/<method>/seed_<k>``)."""
    tail = Path(value).parts[-3:]
    if len(tail) < 3:
        return None
    for ancestor in record.resolve().parents:
        if ancestor.parts[-3:] == tail:
            return str(ancestor)
    return None


def _walk(value: Any, change: Callable[[str], str]) -> Any:
    """``value`` with ``change`` applied to each string of it (lists, dict values)."""
    if isinstance(value, dict):
        return {k: _walk(v, change) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_walk(v, change) for v in value]
    return change(value) if isinstance(value, str) else value


def _moved(raw: dict[str, Any], keys: Sequence[str], src: Path, dst: Path, maps: Maps,
           changes: list[Change]) -> dict[str, Any]:  # fmt: skip
    """The record ``raw`` (as ``src`` holds it) with each path of ``keys`` absolute where it now lies (``changes``)."""
    out = dict(raw)
    for key in keys:
        if key not in raw:
            continue

        def change(text: str, key: str = key) -> str:
            resolved = resolve_recorded(text, src.parent, raw.get(WRITTEN_IN_KEY))
            run_folder = _run_folder_of(text, dst) if key == "log_folder" else None
            if run_folder is not None:
                moved = run_folder
            elif resolved != text:  # relative to ``src``: where it lies, moved with ``src`` by the maps
                moved = mapped(resolved, maps) or resolved
            elif os.path.isabs(text):
                moved = mapped(text, maps) or text
                if moved == text and mapped(text, maps) is None:
                    changes.append(Change(dst, key, text, text, os.path.exists(text), False))
                    return text
            elif shipped_prior(text) is None and Path(text).exists():  # relative to the working directory
                moved = mapped(os.path.abspath(text), maps) or os.path.abspath(text)
            else:
                return text  # a Minari id, a shipped prior's name, a relative path that names nothing here
            changes.append(Change(dst, key, text, str(record_path(moved, dst.parent)), os.path.exists(moved)))
            return moved

        out[key] = _walk(raw[key], change)
    return out


def rebase_records(src: Path, dst: Path, maps: Maps = ()) -> list[Change]:
    """Write the record file ``src`` (a ``bench.yml`` or an ``args.yml``) as ``dst``, its paths relative to ``dst``.

    Paths relative to ``src`` are read against its folder; each absolute one is moved by ``maps``. ``src`` may
    be ``dst``. Returns the paths that change (and, unchanged, the absolute ones no map reaches).
    """
    raw = read_yaml(src, "record")
    if not isinstance(raw, dict):
        raise SystemExit(f"error: {src} is no record (not a mapping)")
    changes: list[Change] = []
    bench = src.name == SETTINGS_NAME
    record = _moved(raw, PATH_SETTINGS if bench else RUN_ARGS_PATHS, src, dst, maps, changes)
    changes = [c for c in changes if c.old != c.new or not c.mapped]
    # (A record in place: only if it changes, or names the folder it was written in, which a published copy leaves out.)
    if src.resolve() != dst.resolve() or any(c.old != c.new for c in changes) or WRITTEN_IN_KEY in raw:
        if bench:
            write_settings(dst.parent, record, record_folder=False)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            write_run_args(record, dst, record_folder=False)
    return changes


def rebase_log_text(text: str, dst: Path, maps: Maps) -> tuple[str, list[Change]]:
    """``text`` of a log written as ``dst``: each absolute path ``maps`` reaches, relative to ``dst``'s folder."""
    changes: list[Change] = []

    def replace(match: re.Match[str]) -> str:
        token = match.group(0)
        path, trail = token.rstrip(".,:;)"), token[len(token.rstrip(".,:;)")) :]
        moved = mapped(path, maps)
        if moved is None:
            changes.append(Change(dst, "text", path, path, os.path.exists(path), False))
            return token
        recorded = record_path(moved, dst.parent)
        changes.append(Change(dst, "text", path, recorded, os.path.exists(moved)))
        return recorded + trail

    return _ABSOLUTE.sub(replace, text), changes


def portable(folder: Path, maps: Maps = ()) -> list[Change]:
    """Rewrite the records under ``folder`` in place (every ``bench.yml``, ``args.yml``, ``logs/*.log``); returns the changes."""
    changes: list[Change] = []
    for record in sorted(folder.rglob(SETTINGS_NAME)) + sorted(folder.rglob("args.yml")):
        changes += rebase_records(record, record, maps)
    for log in sorted(folder.rglob("logs/*.log")):
        text, found = rebase_log_text(log.read_text(), log, maps)
        if text != log.read_text():
            log.write_text(text)
        changes += found
    return changes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="bench or run folders whose records to rewrite")
    parser.add_argument("--map", dest="maps", action="append", type=parse_map, default=[], metavar="OLD=NEW",
                        help="where the files under OLD now lie (repeat; the longest OLD that fits wins)")  # fmt: skip
    args = parser.parse_args(argv)
    missing = [str(f) for f in args.folders if not f.is_dir()]
    if missing:
        raise SystemExit(f"error: no folder {', '.join(missing)}")
    total = 0
    for folder in args.folders:
        for c in portable(folder, args.maps):
            if not c.mapped:
                print(f"{c.file}: {c.key}: {c.old}: no --map reaches it; left as it is")
                continue
            total += 1
            print(f"{c.file}: {c.key}: {c.old} -> {c.new}" + ("" if c.exists else "  (missing here)"))
    print(f"{total} path(s) rewritten")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
