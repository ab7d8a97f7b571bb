"""``helios-sb3 collect``: a domain's scripted play data as a Minari dataset (no download).

Past ``--env`` and ``--out``, the flags are the collectors': those of :data:`COMMON_FLAGS` and those a
collector's module declares in ``COLLECT_OPTIONS`` (argparse keyword arguments by parameter name, e.g.
the kitchen's ``--tasks``, ``--profile``, ``--episode-steps``). A flag reaches the chosen domain's
collector only if its signature takes that parameter; any other given flag is refused in one line.
A collector's module is imported to build the parser, so it must import its simulator where it plays.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sb3_helios.domains import DomainSpec

#: The command's flags every collector may take, by the collector parameter each sets (``--no-progress``: ``progress=False``).
COMMON_FLAGS: Mapping[str, str] = {
    "episodes": "--episodes",
    "seed": "--seed",
    "workers": "--workers",
    "force": "--force",
    "progress": "--no-progress",
}


def collector_function(domain: DomainSpec) -> Callable[..., Any]:
    """The domain's collector (its ``"module:function"`` imported); one-line HeliosError if it cannot be imported."""
    from sb3_helios.common.errors import HeliosError

    if callable(domain.collector):
        return domain.collector
    module, _, name = str(domain.collector).partition(":")
    fix = "fix its DomainSpec.collector or the module's install"
    try:
        collector = getattr(importlib.import_module(module), name)
    except Exception as exc:  # any failure of its module (a SyntaxError too) must not break every command's parser
        raise HeliosError(
            f"{domain.env_id}'s collector {domain.collector!r} cannot be imported ({type(exc).__name__}: {exc}); {fix}"
        ) from None
    if not callable(collector):
        raise HeliosError(f"{domain.env_id}'s collector {domain.collector!r} is not a function; {fix}")
    return collector


def importable_collectors(domains: Sequence[DomainSpec]) -> dict[str, Callable[..., Any]]:
    """The collector of each of ``domains`` that imports, by env id (a broken one must not break every command's parser)."""
    from sb3_helios.common.errors import HeliosError

    found: dict[str, Callable[..., Any]] = {}
    for spec in domains:
        try:
            found[spec.env_id] = collector_function(spec)
        except HeliosError:  # `collect --env` on it says why, in one line
            continue
    return found


def collector_options(collector: Callable[..., Any]) -> dict[str, Mapping[str, Any]]:
    """The flags of ``collector``'s own parameters: its module's ``COLLECT_OPTIONS`` that its signature takes."""
    declared = getattr(inspect.getmodule(collector), "COLLECT_OPTIONS", {})
    return {name: kwargs for name, kwargs in declared.items() if takes(collector, name)}


def takes(collector: Callable[..., Any], name: str) -> bool:
    """Whether ``collector`` accepts the keyword argument ``name`` (a ``**kwargs`` collector accepts any)."""
    parameters = inspect.signature(collector).parameters
    return name in parameters or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())


def default_of(collector: Callable[..., Any], name: str) -> Any:
    """The default of ``collector``'s parameter ``name`` (None: it has none)."""
    parameter = inspect.signature(collector).parameters.get(name)
    return None if parameter is None or parameter.default is inspect.Parameter.empty else parameter.default


def flag(name: str) -> str:
    """The command-line flag that sets the collector parameter ``name``."""
    return COMMON_FLAGS.get(name, "--" + name.replace("_", "-"))


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``collect`` sub-command."""
    from sb3_helios.domains import DOMAINS, default_domain

    collectors = importable_collectors([spec for spec in DOMAINS.values() if spec.collector is not None])
    collecting = [spec for spec in DOMAINS.values() if spec.env_id in collectors]
    with_data = {spec.env_id: spec.dataset_id for spec in collecting}
    parser = subparsers.add_parser(
        "collect",
        help="generate scripted play data (Minari format): " + ", ".join(spec.label or spec.env_id for spec in collecting),
        description=(
            "Generate unstructured play data with a domain's scripted collector and write it as a Minari dataset ("
            + "; ".join(f"{spec.env_id}: {spec.label or spec.name}" for spec in collecting)
            + "). --out is a Minari id (namespace/name-vN, stored under MINARI_DATASETS_PATH, loads with "
            "minari.load_dataset(id)) or a directory (loads with minari.MinariDataset(DIR/'data'))."
        ),
    )
    parser.add_argument(
        "--env", default=None,
        help="the domain: " + ", ".join(with_data) + f" (default: the --out id's, else {default_domain().env_id})",
    )  # fmt: skip
    parser.add_argument(
        "--out", default=None,
        help="Minari id or directory (default: the env's play data: " + ", ".join(with_data.values()) + ")",
    )  # fmt: skip
    episodes = ", ".join(
        f"{env_id} {default_of(fn, 'episodes')}" for env_id, fn in collectors.items() if takes(fn, "episodes")
    )
    parser.add_argument(
        "--episodes", type=int, default=None, help=f"number of episodes (default: the collector's: {episodes})"
    )
    added: list[str] = []
    for collector in collectors.values():  # a parameter two collectors share gets one flag, the first one's
        for name, kwargs in collector_options(collector).items():
            if name not in COMMON_FLAGS and name not in added:
                parser.add_argument(flag(name), dest=name, **{**kwargs, "default": None})
                added.append(name)
    parser.add_argument("--seed", type=int, default=None, help="seed (the data is identical for any --workers)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    parser.add_argument("--force", action="store_true", default=None, help="overwrite an existing dataset at --out")
    parser.add_argument(
        "--no-progress", action="store_false", dest="progress", default=None,
        help="no progress bar (off a terminal: progress lines) or summary table; the one-line summary is still printed",
    )  # fmt: skip
    parser.set_defaults(_collector_flags=(*COMMON_FLAGS, *added))
    return parser


def collector_kwargs(domain: DomainSpec, args: argparse.Namespace) -> dict[str, Any]:
    """The given flags as the collector's kwargs; one-line HeliosError naming any flag it does not take."""
    from sb3_helios.common.errors import HeliosError

    collector = collector_function(domain)
    given = {name: getattr(args, name) for name in args._collector_flags if getattr(args, name) is not None}
    refused = [name for name in given if not takes(collector, name)]
    if refused:
        accepted = [name for name in args._collector_flags if takes(collector, name)]
        raise HeliosError(_refusal(domain, refused, accepted))
    episodes, workers = given.get("episodes"), given.get("workers")
    if isinstance(episodes, int) and isinstance(workers, int) and 1 <= episodes < workers:  # (more would only start idle)
        print(f"note: --workers {workers} for {episodes} episode(s): using {episodes}", file=sys.stderr)
        given["workers"] = episodes
    return given


def _refusal(domain: DomainSpec, refused: list[str], accepted: list[str]) -> str:
    """Which collectors the ``refused`` flags are for, and what ``domain``'s collector takes instead."""
    from sb3_helios.domains import DOMAINS

    others = importable_collectors([spec for spec in DOMAINS.values() if spec.collector is not None])
    owners = [env_id for env_id, collector in others.items() if all(takes(collector, name) for name in refused)]
    names = ", ".join(flag(name) for name in refused)
    if owners:
        whose = " and ".join(f"{env_id}'s" for env_id in owners)
        subject = f"{names} {'is' if len(refused) == 1 else 'are'} for {whose} collector{'s' if len(owners) > 1 else ''}"
    else:
        subject = f"{names}: {domain.env_id}'s collector does not take {'it' if len(refused) == 1 else 'them'}"
    return f"{subject}; {domain.env_id}'s takes: {', '.join(flag(name) for name in accepted) or 'no flag but --out'}"


def run(args: argparse.Namespace) -> int:
    """Run the domain's collector."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.common.validate import check_seed
    from sb3_helios.domains import default_domain, domain_of_dataset, get_domain

    check_seed(args.seed)
    owner = domain_of_dataset(str(args.out)) if args.out is not None else None
    if args.env is not None:
        domain = get_domain(args.env)
        if owner is not None and owner.env_id != domain.env_id:  # a later pretrain would read it as the owner's data
            raise HeliosError(f"--out {args.out} is a version of {owner.env_id}'s play data id; collect {domain.env_id} "
                              f"data under another id (its default: {domain.dataset_id or 'none'})")  # fmt: skip
    else:
        domain = owner or default_domain()
    kwargs = collector_kwargs(domain, args) if domain.collector is not None else {}
    domain.collect(args.out, **kwargs)  # no collector: the domain's own one-line error
    return 0
