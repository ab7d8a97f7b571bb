"""The benchmark's report from the runs on disk: ``evaluations.csv``, the figures, ``phase1/`` and ``results.md``.

Everything here reads files only (each run's ``evaluations.csv``, ``args.yml`` and final zip, the
priors' ``metrics.csv``), so a committed bench folder regenerates its report with ``--report-only``.
The table and the figures hold finished runs only; the others are listed as in progress. The
figures are drawn by :mod:`sb3_helios.plots`, the statistics computed by :mod:`sb3_helios.benchmark.stats`.

What the report says depends on the env's domain (:mod:`sb3_helios.domains`): a domain with a task
list (the kitchen) scores runs in subtasks completed, one without in the success rate (goal
reached); the paper's figures, a compared method's published curve (``MethodSpec.published_curve``),
its zero-shot claim (``DomainSpec.zero_shot_tasks``) and its DPM counts appear only for the domain the
paper is about (``DomainSpec.paper``). What it says of a method is its registry entry
(:mod:`sb3_helios.methods`: its prior, the method it is tested against, its published curve).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_helios import plots
from sb3_helios.benchmark import stats
from sb3_helios.benchmark.evaluations import (
    EVAL_SEED,
    MODES,
    TASK_RATE_COLUMNS,
    TASK_RATES_CSV,
    read_rows,
    read_task_rates,
    task_rates,
    write_rows,
)
from sb3_helios.benchmark.final import FINAL_CSV, final_markdown, final_table, read_final_rows
from sb3_helios.benchmark.jobs import RunOutcome, env_id_of, final_zip_steps, run_dir_of
from sb3_helios.benchmark.settings import (
    PAPER_BUDGET,
    RUN_CSV,
    UNRECORDED_ENV_ID,
    bench_domain,
    prior_of,
    prior_order,
    read_settings,
)
from sb3_helios.benchmark.stats import LATE_POINTS, late_means, seed_curves
from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_write_csv, atomic_write_text
from sb3_helios.common.machine import MACHINE_NAME, machine_kinds
from sb3_helios.domains import DomainSpec
from sb3_helios.methods import METHODS as METHOD_SPECS
from sb3_helios.methods import PRIORS as PRIOR_SPECS
from sb3_helios.methods import method_names
from sb3_helios.train import read_yaml


@dataclass
class BenchResult:
    """Where the benchmark wrote and what happened to each run."""

    out_dir: Path
    evaluations_csv: Path
    learning_curves: Path
    results_md: Path
    phase1_plot: Path | None
    runs: list[RunOutcome] = field(default_factory=list)
    priors: dict[str, str] = field(default_factory=dict)

    @property
    def failed(self) -> list[RunOutcome]:
        """The runs that failed or were skipped (their prior failed)."""
        return [r for r in self.runs if r.status in ("failed", "skipped")]


# --------------------------------------------------------------------------- the rows
def collect_rows(out: Path) -> list[dict[str, Any]]:
    """Every run's evaluation rows in the bench folder, in method order, then seed, env steps and mode."""
    rows = []
    for path in (out / "runs").glob(f"*/seed_*/{RUN_CSV}"):
        rows.extend(read_rows(path))
    return sort_rows(rows)


def sort_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Evaluation rows in method order (the registry's), then seed, env steps and mode."""
    order = {m: i for i, m in enumerate(method_names())}
    return sorted(
        rows,
        key=lambda r: (order.get(r["method"], len(order)), r["method"], r["seed"], r["env_steps"], MODES.index(r["mode"])),
    )


def rows_without_runs(out: Path, table: str = "evaluations.csv") -> list[dict[str, Any]]:
    """The rows of ``out/<table>`` (``evaluations.csv`` or ``task_rates.csv``) whose run has no folder under ``runs/``
    (a report copied without its runs, or a run folder removed): the report keeps them, so that ``--report-only`` never
    drops a point it cannot make again."""
    reader = read_task_rates if table == TASK_RATES_CSV else read_rows
    try:
        previous = reader(out / table)
    except (OSError, KeyError, TypeError, ValueError, csv.Error):  # a damaged table: nothing to keep
        return []
    return [row for row in previous if not (out / "runs" / row["method"] / f"seed_{row['seed']}").is_dir()]


def _kept_note(kept: Mapping[tuple[str, int], int]) -> list[str]:
    """The runs whose points come from the folder's earlier table only (:func:`rows_without_runs`), with their last
    env steps."""
    if not kept:
        return []
    return ["", "Not in the table or the figure, their run folders not being here: the points kept from this folder's "
            "earlier `evaluations.csv` (a run folder under `runs/` replaces them): "
            + ", ".join(f"{m} seed {k} (to {step:,} env steps)" for (m, k), step in kept.items()) + "."]  # fmt: skip


def run_finished(run_dir: Path, env_id: str | None = None) -> bool:
    """Whether the run reached the budget it was trained to (its args.yml).

    An interrupted run has only checkpoints, or the zip that Ctrl-C saves short of that budget.
    ``env_id``: the run's env (None: the one the folder's name ``<env id>_<N>`` says).
    """
    env_id = env_id_of(run_dir) if env_id is None else env_id
    args_path = run_dir / env_id / "args.yml"
    if not args_path.is_file():
        return False
    try:
        steps = final_zip_steps(run_dir, env_id)
        return steps is not None and steps >= int(read_yaml(args_path, "run arguments")["agent_timesteps"])
    except (HeliosError, KeyError, TypeError, ValueError):
        return False


def published_run_finished(folder: Path, last_step: int) -> bool:
    """Whether a run as ``bench/publish_learning.py`` commits it reached its budget.

    That copy keeps the run's curve and ``config/args.yml`` but not train()'s folder (nor, for most
    seeds, the final zip), so :func:`run_finished` cannot tell: it is finished when its curve reaches
    the env-step budget its args.yml records.
    """
    try:
        return last_step >= int(read_yaml(folder / "config" / "args.yml", "run arguments")["n_timesteps"])
    except (HeliosError, KeyError, TypeError, ValueError):
        return False


def split_finished(out: Path, rows: Sequence[Mapping[str, Any]],
                   env_id: str | None = None) -> tuple[list[Mapping[str, Any]], dict[tuple[str, int], int]]:  # fmt: skip
    """(rows of finished runs, {(method, seed): last env steps} of the runs still in progress) of ``env_id``'s runs."""
    finished, in_progress, state = [], {}, {}
    last: dict[tuple[str, int], int] = {}
    for row in rows:
        key = (row["method"], int(row["seed"]))
        last[key] = max(last.get(key, 0), int(row["env_steps"]))
    for row in rows:
        key = (row["method"], int(row["seed"]))
        if key not in state:
            folder = out / "runs" / key[0] / f"seed_{key[1]}"
            run_dir = run_dir_of(folder, key[0], env_id)
            published = not run_dir.exists() and (folder / "config" / "args.yml").is_file()
            state[key] = published_run_finished(folder, last[key]) if published else run_finished(run_dir, env_id)
        if state[key]:
            finished.append(row)
        else:
            in_progress[key] = max(in_progress.get(key, 0), int(row["env_steps"]))
    return finished, in_progress


def final_rows(rows: Sequence[Mapping[str, Any]], method: str, mode: str) -> list[Mapping[str, Any]]:
    """Each seed's last evaluation point of ``method`` in ``mode``."""
    return [curve[-1] for curve in seed_curves(rows, method, mode)]


def method_colours() -> dict[str, str]:
    """One matplotlib colour per registered method (by registration order), the same in every figure of the report."""
    return {m: f"C{i}" for i, m in enumerate(method_names())}


# --------------------------------------------------------------------------- the priors
@dataclass
class PriorFacts:
    """Phase I facts of one prior, for the report."""

    name: str
    path: str
    source: str  # "pretrained here" or "given"
    methods: list[str]
    epochs: int | None = None
    final_loss: float | None = None
    num_clusters: int | None = None
    max_clusters: int | None = None  # the DPM's truncation cap (max_components)
    metrics: list[dict[str, Any]] = field(default_factory=list)
    kind: str = "skill"  # the prior's kind (PriorSpec.kind): "skill" or "flat" (an action prior)
    dpm: bool = False  # whether its methods use a DPM (PriorSpec.dpm); else one Gaussian


def prior_facts(name: str, path: str, given: bool, methods: Sequence[str]) -> PriorFacts:
    """Epochs, final loss and DPM clusters of a prior, from its run's metrics.csv (or the artifact's metadata).

    Its kind and DPM are its registry entry's (:data:`sb3_helios.methods.PRIORS`; another name: a skill model without DPM).
    """
    spec = PRIOR_SPECS.get(name)
    kind, dpm = (spec.kind, spec.dpm) if spec is not None else ("skill", False)
    facts = PriorFacts(name, path, "given" if given else "pretrained here", [m for m in methods if prior_of(m) == name],
                       kind=kind, dpm=dpm)  # fmt: skip
    metrics_csv = Path(path).parent / "metrics.csv"
    if metrics_csv.is_file():
        with open(metrics_csv, newline="") as handle:
            facts.metrics = [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    elif kind == "flat" and Path(path).is_file():
        from sb3_helios.baselines import FlatActionPrior

        facts.metrics = list(FlatActionPrior.load(path).metadata.get("metrics") or [])
    if facts.metrics:
        last = facts.metrics[-1]
        facts.epochs = len(facts.metrics)
        loss = last.get("loss", last.get("nll"))
        facts.final_loss = None if loss is None or loss == "" else float(loss)
        if kind == "skill" and last.get("num_clusters") not in (None, ""):
            facts.num_clusters = int(last["num_clusters"])
    if kind == "skill" and (facts.num_clusters is None or dpm) and Path(path).is_file():
        from sb3_helios.skills.skill_model import SkillModel

        model = SkillModel.load(path)
        if facts.num_clusters is None:
            facts.num_clusters = int(model.n_components)
        if dpm and model.dpm is not None:
            facts.max_clusters = int(model.dpm.max_components)  # the truncation cap pretraining used
    return facts


def _number(text: str) -> Any:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return text
    return int(value) if value.is_integer() and "." not in text and "e" not in text.lower() else value


# --------------------------------------------------------------------------- text
def _fmt(values: Sequence[float], digits: int = 2, scale: float = 1.0) -> str:
    if not values:
        return "–"
    arr = scale * np.asarray(values, dtype=np.float64)
    return f"{arr.mean():.{digits}f} ± {arr.std():.{digits}f}" if len(arr) > 1 else f"{arr[0]:.{digits}f}"


def _shown_path(path: str | Path, base: Path | None = None) -> str:
    """``path`` relative to ``base`` (default: the working directory) when it lies under it, else as given.

    A report names files beside it, not this machine's folders.
    """
    resolved, root = Path(path).resolve(), (Path.cwd() if base is None else Path(base)).resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def _table_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


# --------------------------------------------------------------------------- the report
@dataclass(frozen=True)
class _Scoring:
    """How the report names a run's score: subtasks completed of a task list, or a one-task env's success rate."""

    n_tasks: int
    subtasks: bool  # the domain has a task list (the kitchen): mean_subtasks counts its subtasks

    @classmethod
    def of(cls, domain: DomainSpec, eval_tasks: Sequence[str]) -> _Scoring:
        """The scoring of ``domain``'s runs evaluated on ``eval_tasks``."""
        return cls(len(eval_tasks), domain.task_key is not None)

    @property
    def noun(self) -> str:
        """What a score is, in a sentence: ``subtasks`` or ``success rate``."""
        return "subtasks" if self.subtasks else "success rate"

    @property
    def axis(self) -> str:
        """The score's axis label."""
        return f"subtasks completed (of {self.n_tasks})" if self.subtasks else "success rate (goal reached)"

    def panels(self) -> list[tuple[str, str, float]]:
        """The learning-curve panels, ``(row key, label, top)``: one for a one-task env (its success is its score)."""
        success = ("success_rate", "success rate (all tasks)" if self.subtasks else self.axis, 1.0)
        return [("mean_subtasks", self.axis, float(self.n_tasks)), success] if self.subtasks else [success]


def _comparisons(methods: Sequence[str]) -> list[tuple[str, str]]:
    """``(method, the one it is tested against)`` for the methods of ``methods`` whose pair is there too (registry order)."""
    return [(m, spec.compare_to) for m, spec in METHOD_SPECS.items()
            if m in methods and spec.compare_to is not None and spec.compare_to in methods]  # fmt: skip


def write_report(out: Path, outcomes: Sequence[RunOutcome], prior_paths: Mapping[str, str], n_timesteps: int,
                 eval_tasks: Sequence[str], given: set[str] | frozenset[str] = frozenset(),
                 env_id: str | None = None) -> BenchResult:  # fmt: skip
    """``evaluations.csv``, ``learning_curves.png``, ``performance_profile.png``, ``phase1/`` and ``results.md`` from the runs on disk.

    :param env_id: the runs' env (None: the folder's ``bench.yml``'s; one without an env id: the kitchen).
    """
    out.mkdir(parents=True, exist_ok=True)
    settings = read_settings(out)
    domain = bench_domain(env_id or settings.get("env_id") or UNRECORDED_ENV_ID)
    scoring = _Scoring.of(domain, eval_tasks)
    kept = rows_without_runs(out)
    all_rows = sort_rows([*collect_rows(out), *kept])
    csv_path = out / "evaluations.csv"
    write_rows(all_rows, csv_path)  # every point, finished runs or not
    rows, in_progress = split_finished(out, all_rows, domain.env_id)  # the table and figure: finished runs only
    # Runs known only from the earlier table are unfinished to split_finished (no run folder): said apart.
    kept_keys = {(row["method"], int(row["seed"])) for row in kept}
    kept_runs = {key: step for key, step in in_progress.items() if key in kept_keys}
    in_progress = {key: step for key, step in in_progress.items() if key not in kept_keys}
    curves_path = plots.plot_learning_curves(rows, out / "learning_curves.png", scoring.panels(), MODES, method_colours())
    methods = list(dict.fromkeys([*(r["method"] for r in all_rows), *(o.method for o in outcomes)]))
    facts = _phase1_facts(out, prior_paths, given, methods)
    phase1 = plots.plot_phase1(facts, out / "phase1" / "phase1.png", paper=domain.paper) if facts else None
    # The paper's figures are for its domain's default task list (the kitchen's four).
    paper_tasks = domain.paper and list(eval_tasks) == list(domain.task_names())
    machines = machine_kinds(sorted({path.parent for path in out.glob(f"runs/*/seed_*/**/{MACHINE_NAME}")}))
    lines = _header(settings, methods, n_timesteps, eval_tasks, paper_tasks, domain, machines)
    lines += _final_table(rows, methods, paper_tasks, scoring)
    lines += _table_notes(in_progress, paper_tasks, domain, kept_runs)
    finals = final_table(read_final_rows(out / FINAL_CSV), all_rows)
    lines += final_markdown(finals, len(eval_tasks), success_only=domain.task_key is None)
    lines += rliable_section(rows, methods, len(eval_tasks), out / "performance_profile.png", scoring.subtasks, domain.paper)
    if paper_tasks or not domain.paper:  # on the paper's domain, its claim is about its tasks
        for first, second in _comparisons(methods):
            lines += _gap_section(rows, first, second, domain.paper, scoring)
    if domain.task_key is not None:  # a one-task env's task is its success: the table above
        task_rows = collect_task_rates(out, domain.env_id)
        lines += _task_section(out, task_rows, methods, list(eval_tasks))
        if domain.paper:
            lines += _new_task_section(task_rows, methods, list(eval_tasks), settings, domain)
    lines += _phase1_section(facts, phase1 is not None, domain.paper)
    lines += _invocation_section(outcomes, out)
    md_path = out / "results.md"
    atomic_write_text("\n".join(lines) + "\n", md_path)
    return BenchResult(out, csv_path, curves_path, md_path, phase1, list(outcomes), dict(prior_paths))


def _phase1_facts(out: Path, prior_paths: Mapping[str, str], given: set[str] | frozenset[str],
                  methods: Sequence[str]) -> list[PriorFacts]:  # fmt: skip
    """:func:`prior_facts` of each prior on disk (in the registry's order); their metrics are copied to ``phase1/``."""
    facts = []
    for name in prior_order(prior_paths):
        path = prior_paths[name]
        if Path(path).is_file():
            f = prior_facts(name, path, name in given, methods or method_names())
            facts.append(f)
            if f.metrics:
                atomic_write_csv(f.metrics, out / "phase1" / f"{name}_metrics.csv")
    return facts


def _header(settings: Mapping[str, Any], methods: Sequence[str], n_timesteps: int, eval_tasks: Sequence[str],
            paper_tasks: bool, domain: DomainSpec, machines: Sequence[str] = ()) -> list[str]:  # fmt: skip
    """The title and the paragraph of settings: tasks, dataset, env, budget, evaluation, overrides, the machines the
    runs were made on (``machines``: :func:`~sb3_helios.common.machine.machine_kinds`), comparability."""
    lines = [f"# Learning benchmark: {domain.env_id}", ""]
    if domain.task_key is not None:
        lines.append(f"Tasks evaluated: {', '.join(eval_tasks)} ({len(eval_tasks)} subtasks); trained on: "
                     f"{', '.join(settings.get('tasks') or eval_tasks)}. Dataset: {_dataset_text(settings)}.")  # fmt: skip
    else:
        lines.append(f"Task: {domain.label or domain.env_id}, scored by the success rate (the share of evaluation "
                     f"episodes that reached the goal, the env's `success`). Dataset: {_dataset_text(settings)}.")  # fmt: skip
    env_kwargs = settings.get("env_kwargs") or {}
    if env_kwargs:
        text = f"{domain.name[:1].upper()}{domain.name[1:]} settings: " + ", ".join(
            f"`{k}: {v}`" for k, v in sorted(env_kwargs.items()))  # fmt: skip
        if domain.paper:
            episode_steps = domain.default_env_kwargs.get("max_episode_steps")
            paper_episode = env_kwargs.get("max_episode_steps", episode_steps) == episode_steps
            text += (" (the paper's and the env's own episode length)." if paper_episode else
                     f" (not the paper's: its episodes, like the env's own, are {episode_steps} steps).")  # fmt: skip
        lines.append(text if domain.paper else text + ".")
    lines.append(f"Budget {n_timesteps:,} env steps per run; evaluation every {settings.get('eval_freq', '?')} env steps, "
                 f"{settings.get('eval_episodes', '?')} episodes per mode (episode i seeded {EVAL_SEED} + i for all runs).")  # fmt: skip
    overrides = {m: hp for m, hp in (settings.get("hyperparams") or {}).items() if hp and m in methods}
    if overrides:
        lines.append("Hyperparameters changed from the zoo configs (`-params`): " + "; ".join(
            f"{m}: " + ", ".join(f"`{k}: {v}`" for k, v in sorted(hp.items())) for m, hp in overrides.items()) + ".")  # fmt: skip
    if settings.get("overlap"):
        lines.append("Collection overlapped with the updates (`--overlap`): each rollout's first action comes from the "
                     "policy one update earlier than in SB3's loop.")  # fmt: skip
    if machines:  # (runs made before machine.yml have none)
        lines.append(f"Made on {'; '.join(machines)}: seeded runs repeat exactly on one CPU kind, and part from their "
                     "first evaluation on across kinds (each run's `machine.yml`).")  # fmt: skip
    if not domain.paper:  # no paper figures to compare with
        return lines
    # The paper's figures are for its task list; against another list they would mislead.
    paper_list = domain.task_names()
    if not paper_tasks:
        lines.append(f"**The paper's figures are for its {len(paper_list)} tasks ({', '.join(paper_list)}); "
                     "these tasks differ, so the table has no paper column.**")  # fmt: skip
    elif n_timesteps < PAPER_BUDGET:
        lines.append(f"**The paper's figures are at {PAPER_BUDGET:,} env steps; this benchmark's budget is "
                     f"{n_timesteps:,}, so its numbers are not comparable to them.**")  # fmt: skip
    return lines


def _final_table(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], paper_tasks: bool,
                 scoring: _Scoring | None = None) -> list[str]:  # fmt: skip
    """The mean ± std table of each seed's last point (and the paper's figure, for its tasks).

    A one-task env's score is its success: the table shows it once, in %.
    """
    subtasks = scoring is None or scoring.subtasks
    columns = ["method", "seeds", "env steps"]
    columns += ["subtasks (deterministic)", "subtasks (stochastic)"] if subtasks else []
    columns += ["success det. (%)", "success stoch. (%)",
                f"last {LATE_POINTS} points, det." + ("" if subtasks else " (%)"), "train wall time (s)"]  # fmt: skip
    if paper_tasks:
        columns.append("paper (1.5M env steps)")
    lines = ["", "## Final evaluation (each seed's last point; mean ± std over seeds)", "",
             _table_row(columns), "|" + "---|" * len(columns)]  # fmt: skip
    for method in methods:
        det, sto = final_rows(rows, method, MODES[0]), final_rows(rows, method, MODES[1])
        steps = sorted({int(r["env_steps"]) for r in det})
        steps_text = "–" if not steps else (f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}–{steps[-1]:,}")
        cells = [method, str(len(det)), steps_text]
        if subtasks:
            cells += [_fmt([r["mean_subtasks"] for r in det]), _fmt([r["mean_subtasks"] for r in sto])]
        late = late_means(rows, method, MODES[0])
        cells += [_fmt([r["success_rate"] for r in det], 1, 100), _fmt([r["success_rate"] for r in sto], 1, 100),
                  _fmt(late) if subtasks else _fmt(late, 1, 100), _fmt([r["wall_time_s"] for r in det], 0)]  # fmt: skip
        paper = METHOD_SPECS[method].paper_result if method in METHOD_SPECS else "–"
        lines.append(_table_row(cells + [paper] if paper_tasks else cells))
    return lines


def _paper_text(domain: DomainSpec) -> str:
    """The paper's figures in words: each registered method's :attr:`~sb3_helios.methods.MethodSpec.paper_result`."""
    tasks = domain.task_names()
    results = ", ".join(f"{spec.label or name} {spec.paper_result}" for name, spec in METHOD_SPECS.items()
                        if spec.paper_result != "–")  # fmt: skip
    return (f"Paper (HELIOS, {domain.label or domain.env_id} {'-'.join(tasks)}, 5 seeds; subtasks of {len(tasks)}): "
            f"{results}. ")  # fmt: skip


def _table_notes(in_progress: Mapping[tuple[str, int], int], paper_tasks: bool, domain: DomainSpec | None = None,
                 kept: Mapping[tuple[str, int], int] | None = None) -> list[str]:  # fmt: skip
    """The runs left out (in progress, or only in the earlier table: ``kept``), the paper's figures in words, what the
    columns mean, the curves figure.

    :param domain: the paper's domain, whose default task list is the paper's (None: the bench's default domain).
    """
    lines: list[str] = []
    if in_progress:
        lines += ["", "Not in the table or the figure, because they have not reached their budget yet "
                  "(their points are in `evaluations.csv`; the same command resumes them): "
                  + ", ".join(f"{m} seed {k} (last point {step:,} env steps)" for (m, k), step in in_progress.items()) + "."]  # fmt: skip
    lines += _kept_note(kept or {})
    paper_text = _paper_text(bench_domain() if domain is None else domain) if paper_tasks else ""
    lines += ["", paper_text + "Wall time: training only (evaluations excluded), "
              f"summed over resumed invocations. \"Last {LATE_POINTS} points\": each seed's mean over its last "
              f"{LATE_POINTS} evaluations (deterministic), then mean ± std over seeds; one point of 10 episodes "
              "can be a lucky one.", "", "![learning curves](learning_curves.png)", ""]  # fmt: skip
    return lines


def rliable_section(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], n_tasks: int, path: Path,
                    subtasks: bool = True, paper: bool = True) -> list[str]:  # fmt: skip
    """The report's rliable section (IQM and stratified-bootstrap CIs of each seed's last point) and its
    performance-profile figure at ``path``; a note instead where rliable cannot be imported.

    :param subtasks: scores count subtasks of ``n_tasks`` (a task list); False: a one-task env's success rate.
    :param paper: the paper's domain (the comparisons named are its claim's, not only those of ``methods``).
    """
    lines = ["## IQM and 95 % stratified-bootstrap CIs (rliable)", ""]
    missing = stats.rliable_unavailable()
    if missing is not None:
        return lines + [f"Not computed: rliable does not import here ({missing}). "
                        "`pip install -e \".[report]\"`, then `helios-sb3 bench --report-only --out <folder>`.", ""]  # fmt: skip
    scores = {mode: {m: [float(r["mean_subtasks"]) for r in final_rows(rows, m, mode)] for m in methods} for mode in MODES}
    estimates = {mode: stats.iqm_intervals(scores[mode]) for mode in MODES}
    taus = stats.profile_thresholds(n_tasks)
    panels = [(f"{mode} policy", *stats.performance_profiles(scores[mode], taus)) for mode in MODES]
    score_label = r"subtasks completed $\tau$ (of " + str(n_tasks) + ")" if subtasks else r"success rate $\tau$"
    plots.plot_performance_profiles(panels, taus, n_tasks, method_colours(), path, xlabel=score_label)
    scored = (f"in subtasks completed of {n_tasks} (rliable's normalised score is this divided by {n_tasks})"
              if subtasks else "its success rate (the share of its evaluation episodes that reached the goal)")  # fmt: skip
    pairs = (
        _comparisons(methods)
        if not paper
        else [(m, spec.compare_to) for m, spec in METHOD_SPECS.items() if spec.compare_to is not None]
    )  # the paper's domain names its claim's pairs whatever the bench ran (as its reports always have)
    test = (" (for " + ", ".join(f"{a} against {b}" for a, b in pairs) + ", the Welch interval below is the test)"
            if pairs else "")  # fmt: skip
    lines += [f"Each seed's run scored by its last point (the table above), {scored}: interquartile mean over seeds, "
              "with the 95 % "
              f"percentile interval of rliable's stratified bootstrap over seeds ({stats.BOOTSTRAP_REPS:,} resamples, "
              f"seed {stats.BOOTSTRAP_SEED}, so the same CSVs give the same numbers). At these seed counts: with fewer "
              "than 4 seeds the IQM is the mean, and with 2 or 3 seeds the interval is [lowest seed, highest seed], a "
              f"description of these seeds, not a population interval{test}; one seed has no interval.", "",
              "| method | seeds | IQM det. [95 % CI] | IQM stoch. [95 % CI] |", "|---|---:|---:|---:|"]  # fmt: skip
    for method in methods:
        shown = [estimates[mode].get(method) for mode in MODES]
        runs = [e.n_runs for e in shown if e is not None]
        if runs:
            lines.append(_table_row([method, str(max(runs)), *("–" if e is None else e.text() for e in shown)]))
    above = ("exceeds tau subtasks (rliable's score distribution; at tau = 0, the runs that completed anything)"
             if subtasks else "exceeds a success rate of tau (rliable's score distribution)")  # fmt: skip
    lines += ["", f"Performance profiles (`{path.name}`): the fraction of runs whose last point {above}, with 95 % "
              "bootstrap bands.", "", f"![performance profiles]({path.name})", ""]  # fmt: skip
    return lines


def _gap_section(rows: Sequence[Mapping[str, Any]], first: str, second: str, paper: bool = True,
                 scoring: _Scoring | None = None) -> list[str]:  # fmt: skip
    """``first`` against ``second`` at every budget, with Welch intervals (empty without a common budget).

    :param paper: the paper's domain: the comparison is its claim, with ``second``'s published curve beside it
        (:attr:`~sb3_helios.methods.MethodSpec.published_curve`, where it has one).
    """
    noun = "subtasks" if scoring is None else scoring.noun
    gaps = [g for mode in reversed(MODES) for g in stats.method_gaps(rows, first, second, mode)]
    spec = METHOD_SPECS.get(second) if paper else None  # a published curve is one of the paper's domain
    curve = spec.published_curve if spec is not None else {}
    # Its column is headed by the method's label without its parenthesis ("SPIRL (closed loop)": "published SPIRL").
    name = (spec.label or second).partition(" (")[0] if spec is not None else second
    gap_lines = stats.gap_table(gaps, first, second, published=curve, published_name=name)
    if not gap_lines:
        return []
    late = [g for mode in reversed(MODES) if (g := stats.late_gap(rows, first, second, mode, LATE_POINTS))]
    late_lines = [g.summary(first, second) for g in late]
    claim = f" (the paper's claim: {first} above)" if paper else ""
    source = spec.published_source if spec is not None and spec.published_source else "curve"
    published = f", and the published {source} where it has points" if curve else ""
    return [f"## {first} against {second}, budget by budget{claim}", "",
            f"Mean {noun} over seeds at each budget (stochastic first: the reference evaluates by sampling), "
            f"the difference with its 95 % Welch confidence interval over seeds{published}.", "",
            *gap_lines, "",
            f"Each seed scored by its mean over its last {LATE_POINTS} points (from {late[0].env_steps:,} env steps on; one "
            "point is 10 episodes from nearly the same start, so this is the steadier score), with the Welch interval "
            "over seeds:", "", *late_lines, ""]  # fmt: skip


def collect_task_rates(out: Path, env_id: str | None = None) -> list[dict[str, Any]]:
    """The per-task completion rates of every run on disk (:func:`~sb3_helios.benchmark.evaluations.task_rates`)."""
    rows: list[dict[str, Any]] = []
    for folder in sorted(out.glob("runs/*/seed_*")):
        method, seed = folder.parent.name, folder.name.removeprefix("seed_")
        if not seed.isdigit():
            continue  # not a run folder (seed_0.bak)
        npz = run_dir_of(folder, method, env_id) / "evaluations.npz"
        rows += task_rates(npz if npz.is_file() else folder / "evaluations.npz", method, int(seed))  # or a published copy
    return rows + rows_without_runs(out, TASK_RATES_CSV)


def _task_section(out: Path, rows: Sequence[Mapping[str, Any]], methods: Sequence[str], tasks: Sequence[str]) -> list[str]:
    """``task_rates.csv`` and, per method, each task's completion rate along the curve (empty without per-task arrays)."""
    if not rows:
        return []
    atomic_write_csv(rows, out / TASK_RATES_CSV, TASK_RATE_COLUMNS)
    tasks = [t for t in tasks if any(r["task"] == t for r in rows)]
    lines = ["## Each task along the curve", "",
             "Per-task completion in % of the evaluation episodes, stochastic / deterministic policy, mean over the seeds "
             "evaluated at that point (every run on disk, finished or not; `task_rates.csv` has every point, seed and "
             "policy). Points evaluated before per-task arrays were recorded are not shown.", "",
             _table_row(["method", "env steps", "seeds", *tasks]), "|---|---:|---:|" + "---:|" * len(tasks)]  # fmt: skip
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        for point in stats.shown_budgets([r["env_steps"] for r in mine]):
            here = [r for r in mine if r["env_steps"] == point]
            seeds = sorted({r["seed"] for r in here})

            def rate(task: str, mode: str, here: list[dict[str, Any]] = here) -> str:
                values = [r["rate"] for r in here if r["task"] == task and r["mode"] == mode]
                return f"{100 * np.mean(values):.0f}" if values else "–"

            cells = [f"{rate(t, 'stochastic')} / {rate(t, 'deterministic')}" for t in tasks]
            lines.append(_table_row([method, f"{point:,}", str(len(seeds)), *cells]))
    return lines + [""]


def _dataset_text(settings: Mapping[str, Any]) -> str:
    """The bench's play data for the report: `id`, or `id` + `id` for several datasets used as one."""
    dataset = settings.get("dataset", "?")
    return " + ".join(f"`{d}`" for d in dataset) if isinstance(dataset, list) else f"`{dataset}`"


def _paper_zero_shot(domain: DomainSpec) -> str:
    """The paper's second claim (the tasks :attr:`~sb3_helios.domains.DomainSpec.zero_shot_tasks` adds to ``domain``'s
    default ones), which :func:`_new_task_section` sets the runs beside (it gives no figure for it); empty: none."""
    paper_tasks = domain.task_names()
    new_tasks = [t for t in domain.zero_shot_tasks if t not in paper_tasks]
    if not new_tasks:
        return ""
    added = f"{', '.join(new_tasks[:-1])} and {new_tasks[-1]}" if len(new_tasks) > 1 else new_tasks[0]
    return (f"The paper claims zero-shot adaptation: HELIOS, with its skill prior pretrained on the {len(paper_tasks)}-task "
            f"play data (like D4RL kitchen-mixed) and trained on a task list that adds {added}, completes those new "
            "subtasks too.")  # fmt: skip


def _new_task_section(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], tasks: Sequence[str],
                      settings: Mapping[str, Any], domain: DomainSpec | None = None) -> list[str]:  # fmt: skip
    """For tasks beyond the paper's: how many seeds learnt each one, beside the paper's zero-shot claim (if any).

    :param domain: the paper's domain, whose default task list is the paper's (None: the default domain).
    """
    domain = bench_domain() if domain is None else domain
    paper_tasks = domain.task_names()
    new_tasks = [t for t in tasks if t not in paper_tasks]
    learning = [lt for m in methods for t in new_tasks for mode in reversed(MODES)
                if (lt := stats.task_learning(rows, m, t, mode))]  # fmt: skip
    if not learning:
        return []
    threshold = f"{100 * stats.LEARNED_RATE:.0f} %"

    def percents(values: Sequence[float | None]) -> str:
        return ", ".join("–" if v is None else f"{100 * v:.0f}" for v in values)

    claim = _paper_zero_shot(domain)
    said = [f"{claim} Here the play data is {_dataset_text(settings)}: zero-shot in the paper's sense only if that "
            "data never shows these tasks.", ""] if claim else []  # fmt: skip
    lines = [f"## Tasks beyond the paper's {len(paper_tasks)}" + (" (its zero-shot claim)" if claim else ""), "", *said,
             f"A seed has learnt a task when it completes it in at least {threshold} of the evaluation episodes, "
             f"averaged over its last {LATE_POINTS} points after the one before training (every run on disk with "
             f"per-task arrays, finished or not; a seed with fewer such points is not judged yet: –). The point "
             "before training (0 env steps) is shown apart: a rate already high there is the prior's, not learnt. "
             f"\"Learnt by\": the first env step at which a seed that learnt the task had a {LATE_POINTS}-point "
             f"mean of {threshold}. A seed *reached* a task when some {LATE_POINTS} consecutive trained points "
             f"average {threshold} or more (\"best {LATE_POINTS} points\") from below {threshold} before training, "
             "whether it kept it or not.", "",
             _table_row(["method", "task", "policy", "seeds that learnt it", "seeds that reached it",
                         "before training (%)", f"last {LATE_POINTS} points (%)", f"best {LATE_POINTS} points (%)",
                         "each seed's last point", "learnt by"]),
             "|---|---|---|---:|---:|---|---|---|---|---:|"]  # fmt: skip
    for lt in learning:
        learnt_by = f"{lt.first_learnt:,}" if lt.first_learnt is not None else "–"
        lines.append(_table_row([lt.method, lt.task, lt.mode, f"{lt.learnt_seeds} of {lt.judged_seeds}",
                                 f"{lt.reached_seeds} of {lt.judged_seeds}", percents(lt.untrained_rates),
                                 percents(lt.late_rates), percents(lt.best_rates),
                                 ", ".join(f"{s:,}" for s in lt.last_steps), learnt_by]))  # fmt: skip
    lines.append("")
    for method in methods:
        of_method = [lt for lt in learning if lt.method == method]
        learnt, reached = _seeds_with_any(of_method, "learnt_by_seed"), _seeds_with_any(of_method, "reached_by_seed")
        if learnt:
            kept = [seed for seed, done in learnt.items() if done]
            got = [seed for seed, done in reached.items() if done]
            lines.append(f"- {method}: {len(kept)} of {len(learnt)} judged seeds learnt at least one of these tasks "
                         f"(in either policy){': seed ' + ', '.join(map(str, kept)) if kept else ''}; "
                         f"{len(got)} of {len(reached)} reached one{': seed ' + ', '.join(map(str, got)) if got else ''}.")  # fmt: skip
    return lines + [""]


def _seeds_with_any(learning: Sequence[stats.TaskLearning], attribute: str) -> dict[int, bool]:
    """{seed: whether any of ``learning`` says True for it in ``attribute`` (a per-seed dict)}, seeds in order."""
    seeds: dict[int, bool] = {}
    for lt in learning:
        for seed, flag in getattr(lt, attribute).items():
            seeds[seed] = seeds.get(seed, False) or flag
    return dict(sorted(seeds.items()))


def _phase1_section(facts: Sequence[PriorFacts], with_figure: bool, paper: bool = True) -> list[str]:
    """The priors' table (epochs, final loss, DPM clusters) and the Phase I figure (beside the paper's counts on its domain)."""
    lines = ["## Phase I: the priors", "",
             "| prior | used by | source | epochs | final loss | DPM clusters |", "|---|---|---|---|---|---|"]  # fmt: skip
    for f in facts:
        clusters = "– (action prior)" if f.kind == "flat" else (str(f.num_clusters) if f.dpm
                                                                 else "1 (single Gaussian, no DPM)")  # fmt: skip
        if f.max_clusters is not None and f.num_clusters is not None:
            clusters += f" (cap {f.max_clusters})"
        loss = "–" if f.final_loss is None else f"{f.final_loss:.4g}"
        lines.append(
            f"| {f.name} | {', '.join(f.methods) or '–'} | {f.source} (`{_shown_path(f.path)}`) | {f.epochs or '–'} | {loss} | {clusters} |"
        )
    if with_figure:
        caption = (" (the paper's Fig. 3; the paper reports up to ~12 clusters early, settling at 6-8)" if paper
                   else "")  # fmt: skip
        lines += ["", f"Loss and DPM clusters per epoch{caption}:", "", "![phase 1](phase1/phase1.png)"]
    return lines


def _invocation_section(outcomes: Sequence[RunOutcome], out: Path) -> list[str]:
    """What became of each run in this invocation, with its log (none for ``--report-only``)."""
    if not outcomes:
        return []
    lines = ["", "## This invocation", "", "| method | seed | status | log |", "|---|---|---|---|"]
    for o in outcomes:
        status = o.status + (f": {o.error}" if o.error else "")
        lines.append(f"| {o.method} | {o.seed} | {status} | `{_shown_path(o.log_path, out)}` |")
    return lines
