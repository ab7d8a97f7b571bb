"""The machine a run was made on (``machine.yml``): what decides whether its numbers can be reproduced exactly.

Seeded runs repeat bit for bit on machines of one kind; across CPU kinds, torch's kernels (AVX2 against AVX-512)
round differently and the runs part from their first evaluation on. The record tells which case a user is in:
each start of a run or a pretraining, first or resumed, appends one entry.
"""

from __future__ import annotations

import datetime
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import torch
import yaml

from sb3_helios.common.io import atomic_write_text

MACHINE_NAME = "machine.yml"

#: The packages whose versions decide a run's numbers.
RECORDED_PACKAGES = ("sb3_helios", "stable_baselines3", "torch", "numpy", "gymnasium", "gymnasium_robotics", "mujoco")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux; ``platform.processor()`` elsewhere; "" if unknown)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _version(package: str) -> str | None:
    try:
        return metadata.version(package.replace("_", "-"))
    except metadata.PackageNotFoundError:
        return None


def machine_record(**extra: Any) -> dict[str, Any]:
    """This process's machine: CPU model and torch's kernel level, cores, threads, platform, package versions."""
    record: dict[str, Any] = dict(extra)
    record.update(
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        cpu=cpu_model(),
        cpu_capability=torch.backends.cpu.get_cpu_capability(),  # the SIMD level torch's kernels run at
        cpu_count=os.cpu_count(),
        torch_threads=torch.get_num_threads(),
        cuda=torch.version.cuda if torch.cuda.is_available() else None,
        platform=platform.platform(),
        python=platform.python_version(),
        versions={package: _version(package) for package in RECORDED_PACKAGES},
    )
    return record


def read_machine_records(folder: str | os.PathLike) -> list[dict[str, Any]]:
    """The entries of ``folder/machine.yml`` (none if it is missing or unreadable: it is a record, never an input)."""
    try:
        entries = yaml.safe_load((Path(folder) / MACHINE_NAME).read_text())
    except (OSError, yaml.YAMLError):
        return []
    return [entry for entry in entries if isinstance(entry, dict)] if isinstance(entries, list) else []


def append_machine_record(folder: str | os.PathLike, **extra: Any) -> None:
    """Append this machine's entry (with ``extra``, e.g. the step it starts from) to ``folder/machine.yml``, atomically."""
    entries = [*read_machine_records(folder), machine_record(**extra)]
    atomic_write_text(yaml.safe_dump(entries, sort_keys=False), Path(folder) / MACHINE_NAME)


def machine_kinds(folders: list[str | os.PathLike]) -> list[str]:
    """The distinct ``cpu (cpu_capability)`` kinds the runs of ``folders`` were made on, in order of appearance."""
    kinds: list[str] = []
    for folder in folders:
        for entry in read_machine_records(folder):
            kind = f"{entry.get('cpu') or 'unknown CPU'} ({entry.get('cpu_capability') or '?'})"
            if kind not in kinds:
                kinds.append(kind)
    return kinds
