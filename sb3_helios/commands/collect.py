"""``helios-sb3 collect``: scripted kitchen play data as a Minari dataset (no download)."""

from __future__ import annotations

import argparse

from sb3_helios.envs.kitchen import DEFAULT_TASKS, KITCHEN_TASKS


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``collect`` sub-command."""
    from sb3_helios.data.collect import DATASET_PROFILES, DEFAULT_DATASET_ID, DEFAULT_EPISODES, PLAY_PROFILES

    parser = subparsers.add_parser(
        "collect",
        help="generate scripted FrankaKitchen-v1 play data (Minari format)",
        description=(
            "Generate unstructured multi-task play data for FrankaKitchen-v1 with scripted skills "
            "and write it as a Minari dataset with the spaces of D4RL/kitchen/mixed-v2. --out is a "
            "Minari id (namespace/name-vN, stored under MINARI_DATASETS_PATH, loads with "
            "minari.load_dataset(id)) or a directory (loads with minari.MinariDataset(DIR/'data'))."
        ),
    )
    parser.add_argument("--out", default=DEFAULT_DATASET_ID, help=f"Minari id or directory (default {DEFAULT_DATASET_ID})")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="number of episodes")
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=list(DEFAULT_TASKS),
        metavar="TASK",
        help=f"tasks the play chains use (quote names with spaces); valid: {', '.join(KITCHEN_TASKS)}",
    )
    versions = ", ".join(f"{k} -> {v}" for k, v in DATASET_PROFILES.items())
    parser.add_argument(
        "--profile",
        default=None,
        metavar="{" + ",".join(PLAY_PROFILES) + "}",
        help=f"play profile (script pace, episode length, noise); default: the --out id's version ({versions}), "
        "else the latest",
    )
    parser.add_argument(
        "--episode-steps",
        type=int,
        default=None,
        help="step limit per episode (default: the profile's: "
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
    """Run the collection."""
    from sb3_helios.common.validate import check_seed
    from sb3_helios.data.collect import collect_dataset

    check_seed(args.seed)
    collect_dataset(
        out=args.out,
        episodes=args.episodes,
        tasks=args.tasks,
        seed=args.seed,
        workers=args.workers,
        episode_steps=args.episode_steps,
        profile=args.profile,
        force=args.force,
        progress=not args.no_progress,
    )
    return 0
