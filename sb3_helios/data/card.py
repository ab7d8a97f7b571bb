"""A play dataset's card: what its episodes play and complete, read off its collection summary.

The card answers what a user must know before setting a result on the data beside a
published one: which task orders the episodes play and how often, how often each task
succeeds, which task follows which, and whether the scored chain itself is ever demonstrated
(D4RL ``kitchen-mixed`` never demonstrates its target chain; ``kitchen-complete`` does).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from itertools import pairwise
from typing import Any


def dataset_card(summary: dict[str, Any], target: Sequence[str]) -> dict[str, Any]:
    """The card of a collection ``summary`` (``collect_summary.json``) for the scored chain ``target``.

    Plans are counted by each record's ``plan`` (the chain it set out to play), else by what it attempted.

    :param target: the task chain the benchmark scores, in its order.
    """
    records = summary["episodes_index"]
    target = list(target)
    plans = Counter(" > ".join(r.get("plan", r["attempted"])) for r in records)
    transitions = Counter(f"{a} > {b}" for r in records for a, b in pairwise(r["completed"]))
    target_links = {f"{a} > {b}": transitions.get(f"{a} > {b}", 0) for a, b in pairwise(target)}
    in_order = sum(_contains_in_order(r["completed"], target) for r in records)
    return {
        "dataset_id": summary["dataset_id"],
        "episodes": summary["episodes"],
        "steps": summary["steps"],
        "mean_episode_steps": summary["mean_episode_steps"],
        "max_episode_steps": max(r["steps"] for r in records),
        "target": target,
        "plans": dict(plans.most_common()),
        "per_task": summary["per_task"],
        "transitions": dict(transitions.most_common()),
        "target_links": target_links,
        "episodes_completing_all_targets": sum(set(target) <= set(r["completed"]) for r in records),
        "episodes_completing_target_in_order": in_order,
        "episodes_by_tasks_completed": dict(sorted(Counter(len(r["completed"]) for r in records).items())),
    }


def _contains_in_order(completed: Sequence[str], target: Sequence[str]) -> bool:
    """Whether every task of ``target`` is in ``completed``, in ``target``'s order (others may come between)."""
    position = {t: i for i, t in enumerate(completed)}
    if not all(t in position for t in target):
        return False
    order = [position[t] for t in target]
    return order == sorted(order)


def card_markdown(card: dict[str, Any], command: str | None = None) -> str:
    """The card as a markdown page."""
    lines = [
        f"# Dataset card: {card['dataset_id']}",
        "",
        f"{card['episodes']} episodes, {card['steps']:,} steps (mean {card['mean_episode_steps']:.0f}, "
        f"longest {card['max_episode_steps']}). Scored chain: {' > '.join(card['target'])}.",
        "",
        f"- Episodes that complete all {len(card['target'])} scored tasks: **{card['episodes_completing_all_targets']}**"
        f" (in the scored order: {card['episodes_completing_target_in_order']}).",
        "- Links of the scored chain (one task completed right after the other): "
        + ", ".join(f"{k}: {v}" for k, v in card["target_links"].items())
        + ".",
        f"- Episodes by number of tasks completed: {card['episodes_by_tasks_completed']}.",
        "",
        "## Tasks",
        "",
        "| task | attempts | successes | success rate | mean steps |",
        "|---|---:|---:|---:|---:|",
    ]
    for task, row in card["per_task"].items():
        rate = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f}%"
        steps = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.0f}"
        lines.append(f"| {task} | {row['attempts']} | {row['successes']} | {rate} | {steps} |")
    lines += ["", "## Plans (task orders played) and their counts", "", "| plan | episodes |", "|---|---:|"]
    lines += [f"| {plan} | {n} |" for plan, n in card["plans"].items()]
    lines += ["", "## Transitions between consecutive completed tasks", "", "| from > to | episodes |", "|---|---:|"]
    lines += [f"| {pair} | {n} |" for pair, n in card["transitions"].items()]
    if command:
        lines += ["", f"Command: `{command}`"]
    return "\n".join(lines) + "\n"
