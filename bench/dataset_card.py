"""Write a collected play dataset's card (plans, per-task success, transitions, steps) from its summary.

Reads ``collect_summary.json`` beside the dataset (``helios-sb3 collect`` writes it) and writes
``card.md`` and ``card.json`` into ``--out``.

    python bench/dataset_card.py helios/kitchen-mixed-v0 --out bench/results/kitchen_mixed_v0 \
        --command "helios-sb3 collect --out helios/kitchen-mixed-v0 --episodes 600 --workers 2 --seed 0"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sb3_helios.common.io import atomic_write_text
from sb3_helios.data.card import card_markdown, dataset_card
from sb3_helios.data.kitchen_collect import PlayConfig, check_config, episode_draws
from sb3_helios.data.minari_io import SUMMARY_FILENAME, resolve_output
from sb3_helios.envs.kitchen import DEFAULT_TASKS


def fill_plans(summary: dict) -> None:
    """Give each episode record without one its drawn plan, from its seed (summaries written before plans were recorded)."""
    config = summary["config"]
    config = check_config(
        PlayConfig(
            **{**config, "tasks": tuple(config["tasks"]), "plans": config.get("plans") and tuple(map(tuple, config["plans"]))}
        )
    )
    for record in summary["episodes_index"]:
        record.setdefault("plan", episode_draws(record["seed"], config)[2])


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", help="a dataset id or directory written by `helios-sb3 collect`")
    parser.add_argument("--out", type=Path, required=True, help="folder for card.md and card.json")
    parser.add_argument("--target", nargs="+", default=list(DEFAULT_TASKS), help="the scored chain, in order")
    parser.add_argument("--command", default=None, help="the collection command, recorded in the card")
    args = parser.parse_args(argv)
    summary_path = resolve_output(args.dataset)[1] / SUMMARY_FILENAME
    if not summary_path.is_file():
        raise SystemExit(f"error: no {SUMMARY_FILENAME} at {summary_path}; collect the dataset with `helios-sb3 collect`")
    summary = json.loads(summary_path.read_text())
    fill_plans(summary)
    card = dataset_card(summary, args.target)
    card["wall_time_s"], card["workers"], card["config"] = summary["wall_time_s"], summary["workers"], summary["config"]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(json.dumps(card, indent=2) + "\n", args.out / "card.json")
    atomic_write_text(card_markdown(card, args.command), args.out / "card.md")
    print(card_markdown(card, args.command))
    return card


if __name__ == "__main__":
    main()
