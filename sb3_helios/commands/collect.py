"""``helios-sb3 collect``: a domain's scripted play data as a Minari dataset (no download)."""

from __future__ import annotations

import argparse

from sb3_helios.envs.kitchen import KITCHEN_TASKS

#: Flags only the kitchen's collector takes (its play profiles and task chains).
_KITCHEN_FLAGS = ("tasks", "profile", "episode_steps")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``collect`` sub-command."""
    from sb3_helios.data.collect import DATASET_PROFILES, DEFAULT_EPISODES, PLAY_PROFILES
    from sb3_helios.domains import DOMAINS, default_domain

    collecting = [spec for spec in DOMAINS.values() if spec.collector is not None]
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
    parser.add_argument(
        "--episodes", type=int, default=None,
        help=f"number of episodes (default: the collector's; the kitchen's {DEFAULT_EPISODES})",
    )  # fmt: skip
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        metavar="TASK",
        help=f"kitchen: tasks the play chains use (quote names with spaces); valid: {', '.join(KITCHEN_TASKS)}",
    )
    versions = ", ".join(f"{k} -> {v}" for k, v in DATASET_PROFILES.items())
    parser.add_argument(
        "--profile",
        default=None,
        metavar="{" + ",".join(PLAY_PROFILES) + "}",
        help=f"kitchen: play profile (script pace, episode length, noise); default: the --out id's version ({versions}), "
        "else the latest",
    )
    parser.add_argument(
        "--episode-steps",
        type=int,
        default=None,
        help="kitchen: step limit per episode (default: the profile's: "
        + ", ".join(f"{k} {v.episode_steps}" for k, v in PLAY_PROFILES.items())
        + ")",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed (the data is identical for any --workers)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument("--force", action="store_true", help="overwrite an existing dataset at --out")
    parser.add_argument(
        "--no-progress", action="store_true",
        help="no progress bar (off a terminal: progress lines) or summary table; the one-line summary is still printed",
    )  # fmt: skip
    return parser


def run(args: argparse.Namespace) -> int:
    """Run the domain's collector."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.common.validate import check_seed
    from sb3_helios.domains import default_domain, domain_of_dataset, get_domain

    check_seed(args.seed)
    if args.env is not None:
        domain = get_domain(args.env)
    else:
        domain = (domain_of_dataset(str(args.out)) if args.out is not None else None) or default_domain()
    kwargs = {"seed": args.seed, "workers": args.workers, "force": args.force, "progress": not args.no_progress}
    if args.episodes is not None:
        kwargs["episodes"] = args.episodes
    given = [flag for flag in _KITCHEN_FLAGS if getattr(args, flag) is not None]
    if domain.name == "kitchen":
        kwargs.update({flag: getattr(args, flag) for flag in given})
    elif given:
        names = ", ".join("--" + flag.replace("_", "-") for flag in given)
        raise HeliosError(f"{names}: kitchen collector flag(s); {domain.env_id}'s collector does not take them (drop them)")
    domain.collect(args.out, **kwargs)
    return 0
