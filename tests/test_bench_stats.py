"""The benchmark report's statistics: Welch interval, per-budget gaps, published SPIRL, rliable's IQM and profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from sb3_helios.benchmark import read_rows, write_rows
from sb3_helios.benchmark import stats as bench_stats
from sb3_helios.benchmark.stats import (
    gap_table,
    iqm,
    iqm_intervals,
    late_gap,
    method_gaps,
    performance_profiles,
    profile_thresholds,
    published_value,
    welch_interval,
)
from sb3_helios.cli import main
from sb3_helios.domains import DomainSpec
from sb3_helios.envs.kitchen import DEFAULT_TASKS
from sb3_helios.methods import METHODS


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
    table = gap_table(gaps, "helios", "spirl", published=METHODS["spirl"].published_curve, published_name="SPIRL")
    assert len(table) == 2 + 2 and "| 2.50 |" in table[-1] and "| – |" in table[-2]  # published SPIRL: from 200 k on
    assert " published SPIRL |" in table[0]
    plain = gap_table(gaps, "helios", "spirl")  # an A/B study of one method: no SPIRL column
    assert "published" not in plain[0] and all(line.count("|") == 7 for line in plain) and "| 2.50 |" not in plain[-1]


def test_late_gap_scores_each_seed_by_its_last_points() -> None:
    """Each seed's mean over its own last k points (a seed stopped earlier: its own last k), then Welch over seeds."""
    curves = {("helios", 0): [1.0, 3.0, 4.0], ("helios", 1): [0.0, 2.0, 3.0], ("spirl", 0): [1.0, 1.0, 2.0],
              ("spirl", 1): [4.0, 1.0]}  # fmt: skip
    rows = [{"method": m, "mode": "stochastic", "env_steps": 100_000 * (i + 1), "seed": seed, "mean_subtasks": value}
            for (m, seed), values in curves.items() for i, value in enumerate(values)]  # fmt: skip
    gap = late_gap(rows, "helios", "spirl", "stochastic", points=2)
    assert gap is not None and (gap.n_first, gap.n_second) == (2, 2)
    assert gap.first_mean == pytest.approx((3.5 + 2.5) / 2) and gap.second_mean == pytest.approx((1.5 + 2.5) / 2)
    diff, low, high = welch_interval([3.5, 2.5], [1.5, 2.5])
    assert (gap.difference, gap.low, gap.high) == pytest.approx((diff, low, high))
    assert gap.env_steps == 100_000  # the earliest point any window holds: the spirl seed with two points, from 100 k
    assert late_gap(rows, "helios", "sac", "stochastic", points=2) is None


def test_a_task_is_learnt_by_its_late_rate_not_by_a_lucky_point() -> None:
    from sb3_helios.benchmark.report import _new_task_section

    # Points every 25 k from 0 (before training); seed 3 has only 3 trained points: not judged yet.
    curves = {0: [0.0, 0.9, 0.0, 0.1, 0.0, 0.0, 0.0], 1: [0.4, 0.2, 0.6, 0.7, 0.5, 0.8, 0.7],
              2: [0.0, 0.3, 0.5, 0.5, 0.6, 0.6, 0.3, 0.5], 3: [0.0, 0.9, 0.9, 0.9]}  # fmt: skip
    rows = [{"method": "helios", "seed": seed, "env_steps": 25_000 * i, "mode": "stochastic", "task": "slide cabinet",
             "rate": rate, "episodes": 10} for seed, rates in curves.items() for i, rate in enumerate(rates)]  # fmt: skip
    # Rows that must not count: the other policy, another method, another task.
    rows += [{**r, "mode": "deterministic", "rate": 1.0} for r in rows[:7]]
    rows += [{**r, "method": "spirl", "rate": 1.0} for r in rows[:7]]
    rows += [{**r, "task": "top burner", "rate": 1.0} for r in rows[:7]]
    rows.reverse()  # in no particular order
    learning = bench_stats.task_learning(rows, "helios", "slide cabinet", "stochastic", points=5)
    assert learning is not None
    # Seed 0 peaked at 90 % once and lost it; seed 2's last 5 trained points average exactly 50 %: learnt.
    assert learning.untrained_rates == pytest.approx((0.0, 0.4, 0.0, 0.0))
    assert learning.late_rates[:3] == pytest.approx((0.02, 0.66, 0.5)) and learning.late_rates[3] is None
    assert (learning.learnt_seeds, learning.judged_seeds) == (2, 3)
    assert learning.last_steps == (150_000, 150_000, 175_000, 75_000)
    # Seed 1's window 25-125 k averages 56 %: learnt by 125 k (seed 0's lucky 25 k point does not count).
    assert learning.first_learnt == 125_000
    assert bench_stats.task_learning(rows, "helios", "hinge cabinet", "stochastic") is None
    lines = _new_task_section(rows, ["helios"], [*DEFAULT_TASKS, "slide cabinet"], {"dataset": "helios/play"})
    assert (
        "| helios | slide cabinet | stochastic | 2 of 3 | 2 of 3 | 0, 40, 0, 0 | 2, 66, 50, – | 20, 66, 50, – "
        "| 150,000, 150,000, 175,000, 75,000 | 125,000 |" in lines
    )
    assert any("zero-shot adaptation" in line and "hinge cabinet" in line and "helios/play" in line for line in lines)
    assert learning.seeds == (0, 1, 2, 3) and learning.learnt_by_seed == {0: False, 1: True, 2: True}
    # Seed 0 learnt it in the deterministic rows only (all 1.0): either policy counts.
    # ... but it did so from 100 % before training: the prior's, so it did not reach one.
    assert (
        "- helios: 3 of 3 judged seeds learnt at least one of these tasks (in either policy): seed 0, 1, 2; "
        "2 of 3 reached one: seed 1, 2." in lines
    )
    assert _new_task_section(rows, ["helios"], list(DEFAULT_TASKS), {}) == []  # the paper's four: no such section


def test_a_task_reached_and_lost_counts_as_reached_not_learnt() -> None:
    # Seed 0 holds 60 % for 5 points, then loses it; seed 1 holds 60 % but had 90 % before training.
    curves = {0: [0.0, 0.6, 0.6, 0.6, 0.6, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0], 1: [0.9, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6]}
    rows = [{"method": "helios", "seed": seed, "env_steps": 25_000 * i, "mode": "deterministic", "task": "top burner",
             "rate": rate, "episodes": 10} for seed, rates in curves.items() for i, rate in enumerate(rates)]  # fmt: skip
    learning = bench_stats.task_learning(rows, "helios", "top burner", "deterministic", points=5)
    assert learning is not None
    assert learning.best_rates == pytest.approx((0.6, 0.6)) and learning.late_rates == pytest.approx((0.0, 0.6))
    assert learning.learnt_by_seed == {0: False, 1: True}
    assert learning.reached_by_seed == {0: True, 1: False} and learning.reached_seeds == 1


def test_published_spirl_curve() -> None:
    curve = METHODS["spirl"].published_curve  # the registry holds the published curves
    assert published_value(curve, 200_000) == 2.5 and published_value(curve, 1_000_000) == 2.9
    assert published_value(curve, 260_000) == pytest.approx(2.55)
    assert published_value(curve, 100_000) is None and published_value(curve, 2_000_000) is None
    assert sorted(curve) == list(curve) and published_value({}, 200_000) is None
    assert [n for n, spec in METHODS.items() if spec.published_curve] == ["spirl"]


def test_the_zero_shot_claim_is_the_domains() -> None:
    """The claim's new tasks are those of ``DomainSpec.zero_shot_tasks`` beyond the default list; without: no claim."""
    from sb3_helios.benchmark.report import _new_task_section

    rows = [{"method": "helios", "seed": 0, "env_steps": 25_000 * i, "mode": "stochastic", "task": "c", "rate": 0.8,
             "episodes": 10} for i in range(7)]  # fmt: skip
    toy = DomainSpec("toy", "HeliosToyTasks-v0", factory=dict, default_env_kwargs={"tasks": ["a", "b"]}, task_key="tasks",
                     paper=True, zero_shot_tasks=("a", "b", "c"))  # fmt: skip
    lines = _new_task_section(rows, ["helios"], ["a", "b", "c"], {"dataset": "toy/play"}, toy)
    assert lines[0] == "## Tasks beyond the paper's 2 (its zero-shot claim)"
    assert "pretrained on the 2-task play data" in lines[2] and "adds c, completes" in lines[2] and "toy/play" in lines[2]
    assert "| helios | c | stochastic | 1 of 1 |" in "\n".join(lines)
    quiet = _new_task_section(rows, ["helios"], ["a", "b", "c"], {}, DomainSpec("toy", "HeliosToyTasks-v0", dict,
                              {"tasks": ["a", "b"]}, task_key="tasks", paper=True))  # fmt: skip
    assert quiet[0] == "## Tasks beyond the paper's 2" and "zero-shot" not in "\n".join(quiet)
    assert "| helios | c | stochastic | 1 of 1 |" in "\n".join(quiet)  # the tasks' table all the same


# --------------------------------------------------------------------------- rliable
def test_iqm_is_the_mean_of_the_middle_half() -> None:
    scores = [4.0, 0.0, 2.2, 0.4, 3.5, 1.1, 3.9, 2.0]  # sorted: 0, .4 | 1.1, 2, 2.2, 3.5 | 3.9, 4
    assert iqm(scores) == pytest.approx((1.1 + 2.0 + 2.2 + 3.5) / 4)
    assert iqm(scores) == pytest.approx(stats.trim_mean(scores, 0.25)) and iqm(scores) != pytest.approx(np.mean(scores))
    assert iqm_intervals({"a": scores})["a"].iqm == pytest.approx(2.2)
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)  # under 4 runs nothing is trimmed: the mean


def test_few_seeds_give_the_range_of_the_seeds() -> None:
    """2 and 3 seeds: the IQM is the mean, the 95 % interval [lowest, highest] seed; 1 seed: no interval."""
    estimates = iqm_intervals({"two": [1.0, 3.0], "three": [0.5, 3.0, 1.0], "one": [2.5], "none": []})
    assert set(estimates) == {"two", "three", "one"}
    two, three, one = estimates["two"], estimates["three"], estimates["one"]
    assert (two.n_runs, two.iqm, two.low, two.high) == (2, pytest.approx(2.0), pytest.approx(1.0), pytest.approx(3.0))
    assert (three.iqm, three.low, three.high) == (pytest.approx(1.5), pytest.approx(0.5), pytest.approx(3.0))
    assert (one.low, one.high) == (2.5, 2.5) and one.text() == "2.50" and two.text() == "2.00 [1.00, 3.00]"


def _quantile_seeds(n: int) -> list[float]:
    """n seeds spread as the quantiles of N(2, 0.5): the same population at every n."""
    return list(2.0 + 0.5 * stats.norm.ppf((np.arange(n) + 0.5) / n))


def test_the_interval_holds_the_iqm_narrows_with_seeds_and_is_a_bootstrap_of_the_iqm() -> None:
    estimates = iqm_intervals({n: _quantile_seeds(n) for n in (5, 10, 40)})  # type: ignore[misc]
    widths = []
    for e in estimates.values():
        assert e.low < e.iqm < e.high
        widths.append(e.high - e.low)
    assert widths[0] > widths[1] > widths[2] and widths[2] < 0.5 * widths[0]
    # A plain percentile bootstrap of the trimmed mean over the 40 seeds gives the same interval.
    seeds = np.array(_quantile_seeds(40))
    draws = np.random.default_rng(1).integers(0, 40, size=(4000, 40))
    reference = np.percentile([stats.trim_mean(seeds[i], 0.25) for i in draws], [2.5, 97.5])
    assert (estimates[40].low, estimates[40].high) == pytest.approx(tuple(reference), abs=0.04)
    assert 0.2 < widths[2] < 0.5  # about 2 * 1.96 * 0.5 / sqrt(40) times the IQM's efficiency, not 0 or the range


def test_the_bootstrap_is_seeded_and_leaves_numpys_rng_alone() -> None:
    scores = {"a": _quantile_seeds(10), "b": [0.1, 0.9, 2.0, 2.2, 3.1]}
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = iqm_intervals(scores)
    assert (np.random.get_state()[1] == before).all()
    assert iqm_intervals(scores) == first
    other = iqm_intervals(scores, seed=bench_stats.BOOTSTRAP_SEED + 1)
    assert (other["a"].low, other["a"].high) != (first["a"].low, first["a"].high)
    taus = profile_thresholds(4)
    assert np.array_equal(performance_profiles(scores, taus)[1]["a"], performance_profiles(scores, taus)[1]["a"])


def test_performance_profile_is_the_fraction_of_runs_above_tau() -> None:
    from rliable import library

    taus = profile_thresholds(4)
    assert taus[0] == 0.0 and taus[-1] == 4.0 and len(taus) == 81
    scores = {"a": [0.5, 1.0, 2.5, 4.0], "b": [0.0, 0.0, 1.0, 3.0]}
    profiles, cis = performance_profiles(scores, taus)
    at = {tau: int(np.argmin(abs(taus - tau))) for tau in (0.0, 1.0, 2.0, 3.5, 4.0)}
    a, b = profiles["a"], profiles["b"]
    assert a[at[0.0]] == 1.0 and b[at[0.0]] == 0.5  # strictly above: a run with 0 subtasks is not above tau = 0
    assert (a[at[1.0]], a[at[2.0]], a[at[3.5]], a[at[4.0]]) == (0.5, 0.5, 0.25, 0.0)
    assert (b[at[1.0]], b[at[2.0]], b[at[3.5]]) == (0.25, 0.25, 0.0)
    assert (performance_profiles(scores, [4.5, 10.0])[0]["a"] == 0).all()  # above the best run: nobody
    assert np.all(np.diff(a) <= 0) and np.all(np.diff(b) <= 0)
    for name, values in scores.items():  # rliable's own score distribution
        assert np.allclose(profiles[name], library.score_distributions(np.array(values).reshape(-1, 1), taus))
        low, high = cis[name]
        assert (
            cis[name].shape == (2, len(taus))
            and np.all(low <= profiles[name] + 1e-12)
            and np.all(profiles[name] <= high + 1e-12)
        )
    assert cis["a"][0, at[2.0]] < 0.5 < cis["a"][1, at[2.0]]  # 4 runs: the band is wide


def _published_bench(out: Path, finals: dict[str, list[float]], budget: int = 200_000, **settings: object) -> None:
    """A bench folder as bench/publish_learning.py commits it: bench.yml, each run's curve and config/args.yml."""
    out.mkdir(parents=True)
    (out / "bench.yml").write_text(yaml.safe_dump({"tasks": list(DEFAULT_TASKS), "eval_tasks": list(DEFAULT_TASKS),
                                                   "n_timesteps": budget, "eval_freq": 100_000, "eval_episodes": 10,
                                                   "methods": list(finals), "seeds": [0, 1, 2, 3], **settings}))  # fmt: skip
    for method, values in finals.items():
        for seed, final in enumerate(values):
            folder = out / "runs" / method / f"seed_{seed}"
            (folder / "config").mkdir(parents=True)
            (folder / "config" / "args.yml").write_text(yaml.safe_dump({"n_timesteps": budget, "algo": method}))
            write_rows([{"method": method, "seed": seed, "env_steps": step, "mode": mode, "mean_subtasks": value,
                         "std_subtasks": 0.0, "success_rate": 0.0, "episodes": 10, "wall_time_s": 1.0}
                        for step, value in ((0, 0.0), (100_000, final / 2), (budget, final))
                        for mode in ("deterministic", "stochastic")], folder / "evaluations.csv")  # fmt: skip


def test_the_report_has_the_rliable_section_and_the_profile(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    _published_bench(out, {"helios": [3.0, 3.5, 4.0, 1.0], "spirl": [1.0, 2.0]})
    # A run whose curve stops short of its budget is in progress: not in the table, nor the profile.
    curve = out / "runs" / "spirl" / "seed_1" / "evaluations.csv"
    write_rows([r for r in read_rows(curve) if r["env_steps"] < 200_000], curve)
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert (
        "## IQM and 95 % stratified-bootstrap CIs (rliable)" in md and "![performance profiles](performance_profile.png)" in md
    )
    section = md.split("## IQM")[1].split("\n## ")[0]
    assert "| helios | 4 | 3.25 [" in section  # IQM of 1, 3, 3.5, 4: mean of 3 and 3.5; the mean would be 2.88
    assert "| spirl | 1 | 1.00 | 1.00 |" in section  # seed 1 unfinished: one run, no interval
    assert "| helios | 4 | 200,000 | 2.88 ± 1.14 |" in md  # beside the mean ± std table (published runs count as finished)
    assert "spirl seed 1 (last point 100,000 env steps)" in md
    assert (out / "performance_profile.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = md
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    assert (out / "results.md").read_text() == first  # the fixed bootstrap seed: the report regenerates exactly


def test_the_report_says_so_when_rliable_does_not_import(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken() -> None:
        raise TypeError("deprecate_kwarg() missing 1 required positional argument: 'new_arg_name'")

    monkeypatch.setattr(bench_stats, "_rliable", broken)
    out = tmp_path / "bench"
    _published_bench(out, {"helios": [3.0, 2.0]})
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert "Not computed: rliable does not import here (TypeError: deprecate_kwarg()" in md and ".[report]" in md
    assert "| helios | 2 | 200,000 | 2.50 ± 0.50 |" in md and not (out / "performance_profile.png").exists()


def test_a_report_off_the_papers_domain_draws_the_registrys_comparison_without_the_paper(tmp_path: Path) -> None:
    """On PointMaze (no task list, not the paper's domain): helios against spirl (MethodSpec.compare_to) without the
    paper's claim or the published SPIRL curve, scores as success rates, no paper column and no per-task tables."""
    out = tmp_path / "maze"
    _published_bench(out, {"helios": [1.0, 1.0, 0.0], "spirl": [0.0, 0.0, 1.0], "sac": [0.0, 0.0, 0.0]},
                     env_id="PointMaze_Large-v3", tasks=["success"], eval_tasks=["success"],
                     env_kwargs={"max_episode_steps": 800})  # fmt: skip
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0  # the recorded env, not --env's
    md = (out / "results.md").read_text()
    assert md.startswith("# Learning benchmark: PointMaze_Large-v3\n") and "Task: PointMaze (Large, far corners)" in md
    assert "Pointmaze settings: `max_episode_steps: 800`." in md
    assert "## helios against spirl, budget by budget\n" in md and "the paper's claim" not in md
    assert "published" not in md and "paper (1.5M" not in md and "> 3.7" not in md and "Paper (HELIOS" not in md
    assert "| method | seeds | env steps | success det. (%) | success stoch. (%) | last 5 points, det. (%) |" in md
    # (these curves record no success rates: the late column is the score, each seed's mean of 0, f / 2 and f)
    assert "| helios | 3 | 200,000 | 0.0 ± 0.0 | 0.0 ± 0.0 | 33.3 ± 23.6 |" in md and "subtasks" not in md
    assert "| helios | 3 | 0.67 [0.00, 1.00] | 0.67 [0.00, 1.00] |" in md  # the IQM of the final success rates
    assert "(for helios against spirl, the Welch interval below is the test)" in md
    assert "## Each task along the curve" not in md and "zero-shot" not in md
    # Without spirl there is nothing to compare helios with: no such section, nor a pointer to one.
    other = tmp_path / "maze_no_spirl"
    _published_bench(other, {"helios": [1.0, 0.0], "sac": [0.0, 0.0]}, env_id="PointMaze_Large-v3",
                     tasks=["success"], eval_tasks=["success"])  # fmt: skip
    assert main(["bench", "--report-only", "--out", str(other), "--verbose", "0"]) == 0
    md = (other / "results.md").read_text()
    assert "against spirl" not in md and "Welch interval below" not in md


def test_the_published_column_is_the_compared_methods_curve(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On the paper's domain, helios against spirl sets spirl's ``MethodSpec.published_curve`` beside; none: no column."""
    from dataclasses import replace

    out = tmp_path / "kitchen"
    _published_bench(out, {"helios": [3.0, 3.5], "spirl": [2.0, 2.2]})
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert "| env steps | mode | helios | spirl (seeds) | published SPIRL | helios − spirl [95 % CI] |" in md
    assert "and the published closed-loop SPIRL curve (clvrai/spirl, kitchen-mixed, 280-step episodes) where" in md
    assert "| 2.10 (2) | 2.50 |" in md  # spirl's mean at 200 k, then the published 2.5 there
    monkeypatch.setitem(METHODS, "spirl", replace(METHODS["spirl"], published_curve={100_000: 1.0, 200_000: 1.25}))
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    assert "| 2.10 (2) | 1.25 |" in (out / "results.md").read_text()  # the registry's curve, read when the report is made
    monkeypatch.setitem(METHODS, "spirl", replace(METHODS["spirl"], published_curve={}))
    assert main(["bench", "--report-only", "--out", str(out), "--verbose", "0"]) == 0
    md = (out / "results.md").read_text()
    assert "## helios against spirl, budget by budget (the paper's claim: helios above)" in md
    assert "published SPIRL" not in md and "clvrai" not in md and "| helios − spirl [95 % CI] |" in md
