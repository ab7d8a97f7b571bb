"""Statistics of the benchmark report: one method against another budget by budget, beside a published curve.

The paper's claim is that HELIOS is above SPIRL (the pair is the registry's
:attr:`~sb3_helios.methods.MethodSpec.compare_to`). :func:`method_gaps` states such a claim per
budget as the difference of the two methods' means over seeds with a 95 % Welch confidence
interval (seeds are few, 3-5, so a t interval, not a bootstrap, which would be too narrow there).
:func:`gap_table` can set the second method's published curve beside (the registry's
:attr:`~sb3_helios.methods.MethodSpec.published_curve`: spirl's closed-loop one on the kitchen), so
our spirl is seen beside its own paper's level there.

The rest follows Agarwal et al. (2021), "Deep RL at the edge of the statistical precipice", with
their library rliable (the ``report`` extra; imported only when a report asks for it):
:func:`iqm_intervals` gives each method's interquartile mean over its runs (one run per seed,
scored by its final evaluation) with a 95 % stratified-bootstrap confidence interval, and
:func:`performance_profiles` the fraction of runs scoring above each threshold tau, drawn by
:func:`sb3_helios.plots.plot_performance_profiles`. The benchmark has one task, so a stratum is all of a method's
seeds. The bootstrap seed is fixed (:data:`BOOTSTRAP_SEED`): the same CSVs give the same report.
At the benchmark's seed counts read them with care: with fewer than 4 runs the IQM *is* the mean
(``trim_mean`` cuts ``int(n / 4)`` = 0 runs at each end), and with 2 or 3 runs the percentile
interval is exactly [lowest run, highest run] (the resample that repeats the lowest run n times
has probability (1/n)^n > 2.5 % there), a description of these seeds, not a population interval.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


def published_value(curve: Mapping[int, float], env_steps: int) -> float | None:
    """A published curve (env steps -> score) at ``env_steps``: linear between its points; None outside them or empty."""
    steps = sorted(curve)
    if not steps or not steps[0] <= env_steps <= steps[-1]:
        return None
    return float(np.interp(env_steps, steps, [curve[s] for s in steps]))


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
    def interval_text(self) -> str:
        """The 95 % interval as ``[low, high]`` (an en dash when a side has too few seeds for one)."""
        return "–" if not np.isfinite(self.low) else f"[{self.low:+.2f}, {self.high:+.2f}]"

    def summary(self, first: str, second: str) -> str:
        """One markdown bullet: both means (seeds), the difference with its interval, the verdict."""
        return (f"- {self.mode}: {first} {self.first_mean:.2f} ({self.n_first}), {second} {self.second_mean:.2f} "
                f"({self.n_second}), difference {self.difference:+.2f} {self.interval_text}: {first} is {self.verdict}")  # fmt: skip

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
    from scipy import stats  # here: the report imports this module, the CLI the report's package

    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * se
    return diff, diff - half, diff + half


#: The "late" score averages each seed's last this many evaluation points (100 k env steps at the default grid).
LATE_POINTS = 5


def seed_curves(rows: Sequence[Mapping[str, Any]], method: str, mode: str) -> list[list[Mapping[str, Any]]]:
    """Each seed's evaluation points of ``method`` in ``mode``, in env-step order (seeds in order)."""
    by_seed: dict[int, list[Mapping[str, Any]]] = {}
    for row in rows:
        if row["method"] == method and row["mode"] == mode:
            by_seed.setdefault(int(row["seed"]), []).append(row)
    return [sorted(by_seed[s], key=lambda r: int(r["env_steps"])) for s in sorted(by_seed)]


def late_means(rows: Sequence[Mapping[str, Any]], method: str, mode: str, points: int = LATE_POINTS) -> list[float]:
    """Each seed's mean subtasks over its last ``points`` evaluation points: less noisy than the last point alone."""
    return [float(np.mean([float(r["mean_subtasks"]) for r in curve[-points:]])) for curve in seed_curves(rows, method, mode)]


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
        gaps.append(
            Gap(step, mode, float(np.mean(a[step])), float(np.mean(b[step])), len(a[step]), len(b[step]), diff, low, high)
        )
    return gaps


def late_gap(rows: Sequence[Mapping[str, object]], first: str, second: str, mode: str, points: int) -> Gap | None:
    """:class:`Gap` of each seed's mean over its last ``points`` evaluations (None unless both methods have runs).

    One point is 10 episodes from nearly the same start: the late mean is the steadier score of a seed.
    ``env_steps`` is the earliest budget the window covers over all runs.
    """

    a, b = late_means(rows, first, mode, points), late_means(rows, second, mode, points)
    if not a or not b:
        return None
    start = min(int(curve[-points:][0]["env_steps"]) for m in (first, second) for curve in seed_curves(rows, m, mode))  # type: ignore[arg-type]
    diff, low, high = welch_interval(a, b)
    return Gap(start, mode, float(np.mean(a)), float(np.mean(b)), len(a), len(b), diff, low, high)


#: A seed has learnt a task when its completion rate, averaged over its last :data:`LATE_POINTS` points, is at least this.
LEARNED_RATE = 0.5


@dataclass(frozen=True)
class TaskLearning:
    """How the seeds of one method did on one task in one policy mode (rows of ``task_rates.csv``), seeds in order."""

    method: str
    task: str
    mode: str
    seeds: tuple[int, ...]
    untrained_rates: tuple[float | None, ...]  # the rate at env step 0 (before training); None without that point
    late_rates: tuple[float | None, ...]  # the mean over the last LATE_POINTS trained points; None with fewer
    last_steps: tuple[int, ...]  # each seed's last evaluated env step
    first_learnt: int | None  # the first env step at which a seed that learnt it had a window mean >= LEARNED_RATE
    best_rates: tuple[float | None, ...] = ()  # the best mean over LATE_POINTS consecutive trained points

    @property
    def learnt_by_seed(self) -> dict[int, bool]:
        """Each judged seed (one with enough trained points for a late rate): whether it learnt the task."""
        return {seed: rate >= LEARNED_RATE for seed, rate in zip(self.seeds, self.late_rates) if rate is not None}

    @property
    def reached_by_seed(self) -> dict[int, bool]:
        """Each judged seed: whether RL got it to the task at some time, kept or not.

        A window of trained points at :data:`LEARNED_RATE` or more, from below it before training
        (a rate the untrained policy already had is the prior's, not RL's).
        """
        return {seed: best >= LEARNED_RATE and (before is None or before < LEARNED_RATE)
                for seed, before, best in zip(self.seeds, self.untrained_rates, self.best_rates) if best is not None}  # fmt: skip

    @property
    def reached_seeds(self) -> int:
        """Seeds that :attr:`reached_by_seed` the task."""
        return sum(self.reached_by_seed.values())

    @property
    def learnt_seeds(self) -> int:
        """Seeds whose late rate is at least :data:`LEARNED_RATE`."""
        return sum(self.learnt_by_seed.values())

    @property
    def judged_seeds(self) -> int:
        """Seeds with enough trained points for a late rate."""
        return len(self.learnt_by_seed)


def task_learning(rows: Sequence[Mapping[str, Any]], method: str, task: str, mode: str,
                  points: int = LATE_POINTS) -> TaskLearning | None:  # fmt: skip
    """:class:`TaskLearning` of ``method`` on ``task`` from per-task rows (None if no seed evaluated it).

    A mean over a window of trained points, not a peak: one point is 10 episodes, and a task done at
    one point and lost after is not learnt. The point before training (env step 0) is kept out of
    the window and reported apart: it is what the untrained policy (the prior's skills) already does.
    """
    curves = seed_curves([r for r in rows if r["task"] == task], method, mode)
    if not curves:
        return None
    untrained, late, best, first = [], [], [], []
    for curve in curves:
        untrained.append(float(curve[0]["rate"]) if int(curve[0]["env_steps"]) == 0 else None)
        trained = [r for r in curve if int(r["env_steps"]) > 0]
        rates = [float(r["rate"]) for r in trained]
        windows = [float(np.mean(rates[i - points : i])) for i in range(points, len(rates) + 1)]
        late.append(windows[-1] if windows else None)
        best.append(max(windows) if windows else None)
        if windows and windows[-1] >= LEARNED_RATE:
            first.append(next(int(trained[i + points - 1]["env_steps"]) for i, w in enumerate(windows) if w >= LEARNED_RATE))
    seeds = tuple(int(curve[0]["seed"]) for curve in curves)
    return TaskLearning(method, task, mode, seeds, tuple(untrained), tuple(late),
                        tuple(int(curve[-1]["env_steps"]) for curve in curves), min(first) if first else None,
                        tuple(best))  # fmt: skip


def shown_budgets(budgets: Sequence[int], every: int = 100_000, max_points: int = 12) -> list[int]:
    """The budgets of a per-budget table: all if there are at most ``max_points``, else multiples of ``every`` and the last."""
    budgets = sorted(set(budgets))
    if len(budgets) > max_points:
        budgets = [b for b in budgets if b % every == 0 or b == budgets[-1]]
    return budgets


def gap_table(gaps: Sequence[Gap], first: str, second: str, every: int = 100_000, max_points: int = 12,
              published: Mapping[int, float] | None = None, published_name: str = "") -> list[str]:  # fmt: skip
    """Markdown rows of :func:`method_gaps`: every budget if there are at most ``max_points``,
    else multiples of ``every`` and the last budget.

    :param published: a published curve of ``second`` (:func:`published_value`), set beside in a column
        ``published <published_name>`` (None or empty: no such column).
    """
    if not gaps:
        return []
    budgets = shown_budgets([g.env_steps for g in gaps], every, max_points)
    shown = [g for g in gaps if g.env_steps in set(budgets)]
    column = f" published {published_name or second} |" if published else ""
    lines = [
        f"| env steps | mode | {first} | {second} (seeds) |{column} {first} − {second} [95 % CI] | {first} is |",
        "|---:|---|---:|---:|" + ("---:|" if published else "") + "---|---|",
    ]
    for g in shown:
        value = published_value(published, g.env_steps) if published else None
        cell = (" – |" if value is None else f" {value:.2f} |") if published else ""
        lines.append(
            f"| {g.env_steps:,} | {g.mode} | {g.first_mean:.2f} ({g.n_first}) | {g.second_mean:.2f} ({g.n_second}) |"
            f"{cell} {g.difference:+.2f} {g.interval_text} | {g.verdict} |"
        )
    return lines


# --------------------------------------------------------------------------- rliable: IQM, bootstrap CIs, profiles
#: Seed of every bootstrap in the report (rliable's resampling), so a report regenerates to the same numbers.
BOOTSTRAP_SEED = 0
#: Bootstrap resamples per interval. With the benchmark's 2-5 seeds there are at most 126 distinct
#: resamples of a method's runs, so more would only repeat them.
BOOTSTRAP_REPS = 2000
#: The report's profile thresholds: every 0.05 subtasks from 0 to the number of tasks.
PROFILE_STEPS_PER_TASK = 20


def rliable_unavailable() -> str | None:
    """Why rliable cannot be used here (None when it can): the report then says so and skips its section."""
    try:
        _rliable()
    except Exception as exc:  # ImportError, or the TypeError arch < 8 raises on import under pandas 3
        return f"{type(exc).__name__}: {exc}"
    return None


def _rliable() -> tuple[Any, Any]:
    from rliable import library, metrics

    return library, metrics


@contextlib.contextmanager
def _bootstrap_seed(seed: int) -> Iterator[None]:
    """Seed numpy's global RNG for the duration, then put its state back.

    rliable's ``StratifiedBootstrap`` draws its resamples from ``np.random`` directly (its
    ``random_state`` argument does not reach them, and ``create_performance_profile`` has none),
    so a fixed global seed is what makes its intervals reproducible.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _score_matrices(scores: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """rliable's layout: one ``(runs, tasks)`` matrix per method; the benchmark has one task. Methods without runs are left out."""
    return {name: np.asarray(values, dtype=np.float64).reshape(-1, 1) for name, values in scores.items() if len(values)}


@dataclass(frozen=True)
class IQMEstimate:
    """Interquartile mean of one method's runs and its stratified-bootstrap confidence interval."""

    n_runs: int
    iqm: float
    low: float
    high: float

    def text(self, digits: int = 2) -> str:
        """``IQM [low, high]``; the IQM alone for a single run (a bootstrap of one run is that run)."""
        if self.n_runs < 2:
            return f"{self.iqm:.{digits}f}"
        return f"{self.iqm:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean (rliable's ``aggregate_iqm``: the 25 % trimmed mean over all runs)."""
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(np.asarray(values, dtype=np.float64).reshape(-1, 1)))


def iqm_intervals(scores: Mapping[str, Sequence[float]], level: float = 0.95, reps: int = BOOTSTRAP_REPS,
                  seed: int = BOOTSTRAP_SEED) -> dict[str, IQMEstimate]:  # fmt: skip
    """:class:`IQMEstimate` of each method's run scores (``{method: [score of each run]}``).

    Percentile intervals of rliable's stratified bootstrap over runs, with a fixed seed. Methods
    without runs are left out.
    """
    library, metrics = _rliable()
    matrices = _score_matrices(scores)
    with _bootstrap_seed(seed):
        points, intervals = library.get_interval_estimates(
            matrices, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps, confidence_interval_size=level
        )
    return {name: IQMEstimate(len(m), float(points[name][0]), float(intervals[name][0, 0]), float(intervals[name][1, 0]))
            for name, m in matrices.items()}  # fmt: skip


def profile_thresholds(n_tasks: int, steps_per_task: int = PROFILE_STEPS_PER_TASK) -> np.ndarray:
    """Thresholds tau from 0 to ``n_tasks`` subtasks."""
    return np.linspace(0.0, float(n_tasks), n_tasks * steps_per_task + 1)


def _fraction_above(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    # rliable's score distribution (library.score_distributions: mean of scores > tau over runs and
    # tasks), with every tau at once instead of np.vectorize's loop, which made the bootstrap slow.
    return (np.asarray(scores).reshape(-1, 1) > np.asarray(taus).reshape(1, -1)).mean(axis=0)


def performance_profiles(scores: Mapping[str, Sequence[float]], taus: Sequence[float] | np.ndarray, level: float = 0.95,
                         reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED,
                         ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:  # fmt: skip
    """Performance profiles (rliable's score distributions): for each method, the fraction of its runs
    scoring strictly above each tau, and their ``(2, len(taus))`` stratified-bootstrap intervals."""
    library, _ = _rliable()
    taus = np.asarray(taus, dtype=np.float64)
    with _bootstrap_seed(seed):
        profiles, cis = library.create_performance_profile(
            _score_matrices(scores), taus, custom_profile_func=_fraction_above, reps=reps, confidence_interval_size=level
        )
    return ({k: np.asarray(v, dtype=np.float64) for k, v in profiles.items()},
            {k: np.asarray(v, dtype=np.float64) for k, v in cis.items()})  # fmt: skip
