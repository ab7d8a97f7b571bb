"""Statistics of the benchmark report: helios against spirl budget by budget, beside published SPIRL.

The paper's claim is that HELIOS is above SPIRL. :func:`method_gaps` states it per budget as
the difference of the two methods' means over seeds with a 95 % Welch confidence interval
(seeds are few, 3-5, so a t interval, not a bootstrap, which would be too narrow there).
:data:`PUBLISHED_SPIRL_CL` holds the published closed-loop SPIRL curve so our spirl can be set
beside its own paper's level.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

#: Published closed-loop SPIRL ("SPiRLv2", clvrai/spirl README, kitchen-mixed, 280-step
#: episodes, read off ``docs/resources/kitchen_results_cl.png``): env steps -> subtasks of 4.
PUBLISHED_SPIRL_CL: dict[int, float] = {200_000: 2.5, 320_000: 2.6, 1_000_000: 2.9, 1_300_000: 2.95}


def published_spirl(env_steps: int) -> float | None:
    """The published SPIRL curve at ``env_steps`` (linear between its points; None outside them)."""
    steps = sorted(PUBLISHED_SPIRL_CL)
    if not steps[0] <= env_steps <= steps[-1]:
        return None
    return float(np.interp(env_steps, steps, [PUBLISHED_SPIRL_CL[s] for s in steps]))


@dataclass(frozen=True)
class Gap:
    """``first`` minus ``second`` at one budget: means over seeds and the 95 % CI of the difference."""

    env_steps: int
    mode: str
    first_mean: float
    second_mean: float
    n_first: int
    n_second: int
    difference: float
    low: float
    high: float

    @property
    def verdict(self) -> str:
        """Above, below or not distinguishable at 95 %."""
        if not np.isfinite(self.low):
            return "too few seeds"
        if self.low > 0:
            return "above"
        if self.high < 0:
            return "below"
        return "not distinguishable"


def welch_interval(first: Sequence[float], second: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Difference of means and its Welch t confidence interval (NaNs if a side has < 2 values)."""
    a, b = np.asarray(first, float), np.asarray(second, float)
    diff = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return diff, float("nan"), float("nan")
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = float(np.sqrt(va + vb))
    if se == 0.0:
        return diff, diff, diff
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * se
    return diff, diff - half, diff + half


def method_gaps(rows: Sequence[Mapping[str, object]], first: str, second: str, mode: str) -> list[Gap]:
    """:class:`Gap` of ``first`` over ``second`` at every budget both evaluated (per-seed mean subtasks)."""

    def by_step(method: str) -> dict[int, list[float]]:
        out: dict[int, list[float]] = {}
        for r in rows:
            if r["method"] == method and r["mode"] == mode:
                out.setdefault(int(r["env_steps"]), []).append(float(r["mean_subtasks"]))  # type: ignore[arg-type]
        return out

    a, b = by_step(first), by_step(second)
    gaps = []
    for step in sorted(set(a) & set(b)):
        diff, low, high = welch_interval(a[step], b[step])
        gaps.append(Gap(step, mode, float(np.mean(a[step])), float(np.mean(b[step])), len(a[step]), len(b[step]),
                        diff, low, high))
    return gaps


def gap_table(gaps: Sequence[Gap], first: str, second: str, every: int = 100_000, max_points: int = 12) -> list[str]:
    """Markdown rows of :func:`method_gaps`: every budget if there are at most ``max_points``,
    else multiples of ``every`` and the last budget."""
    if not gaps:
        return []
    budgets = sorted({g.env_steps for g in gaps})
    if len(budgets) > max_points:
        budgets = [b for b in budgets if b % every == 0 or b == budgets[-1]]
    shown = [g for g in gaps if g.env_steps in set(budgets)]
    lines = [f"| env steps | mode | {first} | {second} (seeds) | published SPIRL | {first} − {second} [95 % CI] | {first} is |",
             "|---:|---|---:|---:|---:|---|---|"]
    for g in shown:
        published = published_spirl(g.env_steps)
        ci = "–" if not np.isfinite(g.low) else f"[{g.low:+.2f}, {g.high:+.2f}]"
        lines.append(f"| {g.env_steps:,} | {g.mode} | {g.first_mean:.2f} ({g.n_first}) | {g.second_mean:.2f} ({g.n_second}) | "
                     f"{'–' if published is None else f'{published:.2f}'} | {g.difference:+.2f} {ci} | {g.verdict} |")
    return lines
