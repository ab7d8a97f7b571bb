"""Skill priors shipped with the package, usable by name wherever a skill model path is taken.

``helios-sb3 train --algo helios --prior kitchen-helios``, ``helios-sb3 bench --prior-helios
kitchen-helios`` and the zoo plugin's ``HELIOS_PRIOR=kitchen-helios`` all load the packaged file;
runs record the name, so their records are the same on every machine. A local file of the same
name wins over the shipped one (a path is always a path).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

PRIORS_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ShippedPrior:
    """A packaged skill model and where it came from.

    :param method: the method it is the prior of (``helios``: with its DPM; ``spirl``: one Gaussian).
    :param source: the committed run folder whose ``skill_model.pt`` it is (its README gives the command).
    """

    name: str
    filename: str
    method: str
    dataset_id: str
    config: str
    epochs: int
    source: str

    @property
    def path(self) -> Path:
        """The packaged file."""
        return PRIORS_DIR / self.filename


#: The default kitchen priors: 100 epochs on ``helios/kitchen-scripted-v2``, seed 0 (the benchmark's).
SHIPPED_PRIORS: dict[str, ShippedPrior] = {
    p.name: p
    for p in (
        ShippedPrior("kitchen-helios", "kitchen-helios.pt", "helios", "helios/kitchen-scripted-v2", "kitchen", 100,
                     "bench/results/prior_helios_e100"),
        ShippedPrior("kitchen-spirl", "kitchen-spirl.pt", "spirl", "helios/kitchen-scripted-v2", "spirl", 100,
                     "bench/results/prior_spirl_e100"),
    )
}  # fmt: skip


def shipped_prior(value: str | os.PathLike) -> ShippedPrior | None:
    """The shipped prior ``value`` names (``None`` for a path, or where a local file of that name exists)."""
    name = str(value)
    if name not in SHIPPED_PRIORS or Path(name).exists():
        return None
    return SHIPPED_PRIORS[name]


def resolve_prior(value: str | os.PathLike) -> Path:
    """The file ``value`` stands for: a shipped prior's packaged file, else the path itself."""
    shipped = shipped_prior(value)
    return shipped.path if shipped is not None else Path(value)


def prior_record(value: str | os.PathLike) -> str:
    """How a run records its prior: a shipped prior's name as given, else the absolute path."""
    return str(value) if shipped_prior(value) is not None else str(Path(value).resolve())


def shipped_names() -> str:
    """The shipped priors' names, for messages."""
    return ", ".join(SHIPPED_PRIORS)
