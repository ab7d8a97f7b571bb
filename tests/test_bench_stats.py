"""The benchmark report's comparison statistics: Welch interval, per-budget gaps, published SPIRL."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sb3_helios.bench_stats import PUBLISHED_SPIRL_CL, gap_table, method_gaps, published_spirl, welch_interval


def test_welch_interval_matches_scipy() -> None:
    a, b = [3.1, 3.8, 3.5], [1.0, 0.2, 1.9, 0.7]
    diff, low, high = welch_interval(a, b)
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(a) - np.mean(b))
    assert (low, high) == pytest.approx((ci.low, ci.high))
    assert all(np.isnan(welch_interval([1.0], [0.0, 1.0])[1:]))


def test_gaps_per_budget_and_verdicts() -> None:
    rows = [{"method": m, "mode": "stochastic", "env_steps": step, "seed": seed, "mean_subtasks": value}
            for m, step, seed, value in [
                ("helios", 100_000, 0, 1.0), ("helios", 100_000, 1, 2.0), ("spirl", 100_000, 0, 1.5), ("spirl", 100_000, 1, 1.4),
                ("helios", 200_000, 0, 3.5), ("helios", 200_000, 1, 3.7), ("spirl", 200_000, 0, 1.0), ("spirl", 200_000, 1, 1.2),
                ("helios", 300_000, 0, 3.5), ("sac", 300_000, 0, 0.0)]]  # fmt: skip
    gaps = method_gaps(rows, "helios", "spirl", "stochastic")
    assert [g.env_steps for g in gaps] == [100_000, 200_000]  # 300 k: no spirl point
    assert [g.verdict for g in gaps] == ["not distinguishable", "above"]
    assert gaps[1].difference == pytest.approx(2.5) and gaps[1].n_first == gaps[1].n_second == 2
    reversed_gaps = method_gaps(rows, "spirl", "helios", "stochastic")
    assert reversed_gaps[1].verdict == "below"
    table = gap_table(gaps, "helios", "spirl")
    assert len(table) == 2 + 2 and "| 2.50 |" in table[-1] and "| – |" in table[-2]  # published SPIRL: from 200 k on


def test_published_spirl_curve() -> None:
    assert published_spirl(200_000) == 2.5 and published_spirl(1_000_000) == 2.9
    assert published_spirl(260_000) == pytest.approx(2.55)
    assert published_spirl(100_000) is None and published_spirl(2_000_000) is None
    assert sorted(PUBLISHED_SPIRL_CL) == list(PUBLISHED_SPIRL_CL)
