"""Where the benchmark's runs execute: one module per backend, picked by name from :data:`BACKENDS`.

Adding a backend is one entry here and one module with a :class:`~sb3_helios.backends.base.Backend`
subclass. The modules load on demand: ``ray`` and ``submitit`` are optional extras.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from sb3_helios.common.errors import HeliosError

#: ``--backend`` name -> (module, class, the optional package it needs and its extra).
BACKENDS: dict[str, tuple[str, str, str | None]] = {
    "local": ("sb3_helios.backends.local", "LocalBackend", None),
    "ray": ("sb3_helios.backends.ray", "RayBackend", "ray"),
    "slurm": ("sb3_helios.backends.slurm", "SlurmBackend", "submitit"),
}
#: The pip extra that installs each optional package.
EXTRAS: dict[str, str] = {"ray": "ray", "submitit": "slurm"}


def backend_class(name: str) -> type:
    """The Backend class of ``name``; a one-line error for an unknown name or a missing optional package."""
    if name not in BACKENDS:
        raise HeliosError(f"unknown --backend {name!r}; choose one of: {', '.join(BACKENDS)}")
    module_name, class_name, package = BACKENDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if package is None or exc.name is None or exc.name.split(".")[0] != package:
            raise
        raise HeliosError(f"--backend {name} needs {package}, which is not installed: pip install -e \".[{EXTRAS[package]}]\" "
                          f"(or pip install {package})") from None  # fmt: skip
    return getattr(module, class_name)


def make_backend(name: str, **options: Any) -> Any:
    """The backend ``name`` built with its ``options`` (checked now, before any work: a one-line error if bad)."""
    cls = backend_class(name)
    known = set(inspect.signature(cls.__init__).parameters) - {"self"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise HeliosError(f"--backend {name} takes no option(s) {unknown}; its options: {', '.join(sorted(known))}")
    return cls(**options)
