"""``agentcomm paper``: every experiment SPEC.md §7 lists, run in process, in one report.

Experiments (all with the same episodes and seeds):

* main sweep: 3 tasks x 5 methods x 6 dimensions x 11 levels (29 700 episodes at 30), timed;
* failure modes of the main sweep at the clean, middle and maximum level of every dimension
  (re-run with traces; ``agentcomm report OUT/main`` tabulates every level);
* R2's fixed conditions (loss 20 % and 50 %) for the R1-R5 block;
* Gilbert-Elliott: NAV, Full-Comm vs ResilientComm, burstiness b = 0 and 0.9 (and Bernoulli
  loss beside them) at 0 / 40 / 80 % mean loss;
* bandwidth-normalized: NAV, every method, per-link budgets of 1x and 2x 12 800 bits at
  0 / 40 / 80 % loss;
* lambda ablation: CP, ResilientComm, lambda in {0, 0.1, 0.3, 0.5, 1, 2} x stale memory
  {0, 4, 8, 12, 20} (the static scene SPEC.md §4 defines, and a dynamic one with
  ``object_speed`` 0.1 beside it, where stale content is wrong);
* joint grid: NAV, every method, loss {0, 16, ..., 80 %} x bandwidth collapse {0, 10, ..., 100 %};
* runtime of the main sweep and of the whole command.

Every experiment's episodes are written to ``OUT/<experiment>/results.csv`` (the main sweep as a
full ``bench --out`` directory), the report to ``OUT/report/report.md``.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from agentcomm.bench.conditions import ALL_DIMENSIONS, ALL_METHODS, ALL_TASKS, BenchSettings
from agentcomm.bench.results import EPISODE_FIELDS, write_results
from agentcomm.bench.sweep import BenchResults, SummaryRecord, run_bench
from agentcomm.report import standard as std
from agentcomm.report.build import Report, Section, merge, standard_sections, with_n
from agentcomm.report.data import ReportData, method_label
from agentcomm.report.figures import BAND, STYLES, line_panels, value_heatmaps
from agentcomm.report.tables import Table, decimals, pm
from agentcomm.settings import ChannelSettings

GE_LOSSES = (0.0, 0.4, 0.8)
GE_BURSTS = (None, 0.0, 0.9)
GE_METHODS = ("full", "resilient")
BUDGETS = (1.0, 2.0)
BUDGET_LOSSES = (0.0, 0.4, 0.8)
LAMBDAS = (0.0, 0.1, 0.3, 0.5, 1.0, 2.0)
STALE_SHOWN = (0, 4, 8, 12, 20)
#: Lambda ablation scenes: (name, CP task parameters, fixed channel under the stale sweep).
#: The published ablation is the static scene; the other two show when lambda can matter.
LAMBDA_SCENES = (("static scene", {}, ChannelSettings()),
                 ("dynamic scene (object_speed 0.1)", {"object_speed": 0.1}, ChannelSettings()),
                 ("dynamic scene + 50 % loss", {"object_speed": 0.1}, ChannelSettings(loss=0.5)))
JOINT_LOSSES = (0.0, 0.16, 0.32, 0.48, 0.64, 0.8)
FAILURE_LEVELS = (0, 5, 10)

Progress = Callable[[int, str], None]


@dataclass(frozen=True)
class PaperPlan:
    episodes: int = 30
    seed: int = 42
    failures: bool = True
    failure_levels: tuple[int, ...] = FAILURE_LEVELS
    parallel: bool = True     # main-sweep figures and failure modes in a second process
    html: bool = False        # also write report.html (one self-contained page)

    def __post_init__(self) -> None:
        BenchSettings(episodes=self.episodes, seed=self.seed)  # validates both

    def base(self, **kw) -> BenchSettings:
        return BenchSettings(episodes=self.episodes, seed=self.seed, **kw)

    def main(self) -> BenchSettings:
        return self.base(tasks=ALL_TASKS, methods=ALL_METHODS, sweep=ALL_DIMENSIONS)

    def total_episodes(self) -> int:
        e = self.episodes
        main = 3 * 5 * 6 * 11 * e
        fail = 3 * 5 * (1 + 6 * (len(self.failure_levels) - 1)) * e if self.failures else 0
        r2 = 2 * 3 * 5 * 2 * e
        ge = len(GE_LOSSES) * len(GE_BURSTS) * len(GE_METHODS) * 2 * e
        bud = len(BUDGETS) * len(BUDGET_LOSSES) * 5 * 2 * e
        lam = len(LAMBDA_SCENES) * (len(LAMBDAS) + 1) * 11 * e
        joint = len(JOINT_LOSSES) * 5 * 11 * e
        return main + fail + r2 + ge + bud + lam + joint


@dataclass
class Experiment:
    name: str
    seconds: float = 0.0
    episodes: int = 0
    unique: int = 0
    rows: list[dict] = field(default_factory=list)    # episode rows with experiment columns


def _run(settings: BenchSettings, progress: Progress | None, label: str) -> BenchResults:
    def tick(n: int, what: str) -> None:
        if progress:
            progress(n, f"{label}: {what}")

    return run_bench(settings, progress=tick)


def _episode_rows(res: BenchResults, **extra) -> list[dict]:
    return [{**extra, **asdict(e)} for e in res.episodes]


def _write_rows(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not rows:
        path.write_text("")
        return
    names = [k for k in rows[0] if k not in EPISODE_FIELDS] + EPISODE_FIELDS
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for r in rows:
            w.writerow(["" if r[k] is None else r[k] for k in names])


def _fixed(res: BenchResults) -> dict[tuple[str, str], SummaryRecord]:
    """The non-clean condition's summary per (task, method) of a fixed-condition run."""
    return {(s.task, s.method): s for s in res.summary if s.level is None}


def _clean(res: BenchResults) -> dict[tuple[str, str], SummaryRecord]:
    return {(s.task, s.method): s for s in res.summary if s.impairment == "clean"}


# ------------------------------------------------------------------------------ experiments

def gilbert_elliott(plan: PaperPlan, progress: Progress | None) -> tuple[Experiment, Table]:
    exp = Experiment("gilbert_elliott")
    cells: dict[tuple, SummaryRecord] = {}
    for loss in GE_LOSSES:
        for burst in GE_BURSTS:
            if loss == 0.0 and burst is None:
                ch = ChannelSettings()
            else:
                ch = ChannelSettings(loss=loss, burst=burst)
            res = _run(plan.base(tasks=("nav",), methods=GE_METHODS, channel=ch), progress,
                       "Gilbert-Elliott")
            exp.seconds += res.seconds
            exp.episodes += len(res.episodes)
            exp.rows += _episode_rows(res, loss=loss, burst=burst)
            got = _fixed(res) if not ch.is_clean() else _clean(res)
            for m in GE_METHODS:
                cells[(m, loss, burst)] = got[("nav", m)]
    rows = []
    for m in GE_METHODS:
        for loss in GE_LOSSES:
            vals = [cells[(m, loss, b)] for b in GE_BURSTS]
            rows.append([method_label(m), f"{100 * loss:g} %",
                         *[pm(v.mean, v.ci95) for v in vals],
                         vals[2].mean - vals[1].mean])
    table = Table("gilbert_elliott", "Gilbert-Elliott bursty loss, NAV: waypoints reached (%, "
                  "mean ± 95 % CI)", ["method", "mean loss", "Bernoulli", "GE b = 0",
                                      "GE b = 0.9", "b 0.9 − b 0"], rows,
                  note="Gilbert-Elliott: 2 % loss in Good, 95 % in Bad, stationary Bad "
                       "probability (p - 0.02) / 0.93, lag-1 autocorrelation b; a 0 % target is "
                       "lossless (docs/decisions.md). Copies of one step share the chain state. "
                       "Last column: difference of means, percentage points.",
                  formats={"b 0.9 − b 0": "+.1f"})
    return exp, table


def budgets(plan: PaperPlan, progress: Progress | None) -> tuple[Experiment, Table]:
    exp = Experiment("budget")
    cells: dict[tuple, SummaryRecord] = {}
    for k in BUDGETS:
        for loss in BUDGET_LOSSES:
            ch = ChannelSettings(budget=k, loss=loss)
            res = _run(plan.base(tasks=("nav",), methods=ALL_METHODS, channel=ch), progress,
                       "budgets")
            exp.seconds += res.seconds
            exp.episodes += len(res.episodes)
            exp.rows += _episode_rows(res, budget=k, loss=loss)
            for key, s in _fixed(res).items():
                cells[(key[1], k, loss)] = s
    cols = [(k, loss) for k in BUDGETS for loss in BUDGET_LOSSES]
    rows = []
    for m in ALL_METHODS:
        rows.append([method_label(m), *[pm(cells[(m, k, lo)].mean, cells[(m, k, lo)].ci95)
                                        for k, lo in cols],
                     cells[(m, 1.0, 0.0)].payload_bits_per_step])
    table = Table("budget", "Bandwidth-normalized budgets, NAV: waypoints reached (%, mean ± "
                  "95 % CI)", ["method", *[f"{k:g}x, loss {100 * lo:g} %" for k, lo in cols],
                               "payload bits/step at 1x"], rows,
                  note="Per-link, per-step budget of k x 12 800 bits shared by the step's "
                       "copies; copies beyond it are truncated in copy order. Payload bits: "
                       "what was put on the wire (measured).",
                  formats={"payload bits/step at 1x": ",.0f"})
    return exp, table


def lambda_ablation(plan: PaperPlan, progress: Progress | None
                    ) -> tuple[Experiment, list[Table], dict]:
    exp = Experiment("lambda_ablation")
    tables, panels = [], {}
    for k, (scene, params_cp, channel) in enumerate(LAMBDA_SCENES):
        tp = {"cp": params_cp} if params_cp else {}
        curves: dict[str, tuple] = {}
        rows = []
        runs = [(f"λ = {lam:g}", "resilient", {"resilient": {"lambda": lam}}) for lam in LAMBDAS]
        runs.append(("Full-Comm (reference)", "full", {}))
        for label, method, params in runs:
            res = _run(plan.base(tasks=("cp",), methods=(method,), sweep=("stale",),
                                 channel=channel, method_params=params, task_params=tp),
                       progress, f"lambda ablation ({scene})")
            exp.seconds += res.seconds
            exp.episodes += len(res.episodes)
            lam = params.get("resilient", {}).get("lambda")
            exp.rows += _episode_rows(res, scene=scene, lam=lam)
            c = ReportData(res).curve("cp", method, "stale")
            curves[label] = (c.severity, c.mean, c.ci95)
            shown = [c.mean[list(c.severity).index(s)] for s in STALE_SHOWN]
            rows.append([label, *shown, float(np.trapezoid(c.mean, c.severity / c.severity[-1]))
                         / c.mean[0] * 100 if c.mean[0] else None])
        tables.append(Table(f"lambda_ablation_{k}",
                            f"Lambda ablation, CP ({scene}): F1 (%) against stale memory",
                            ["method", *[f"stale {s}" for s in STALE_SHOWN], "AURC %"], rows,
                            note="ResilientComm fusion weight exp(-lambda (tau - min tau)); "
                                 "lambda = 0 weights every buffered sender fully. AURC over the "
                                 "full 11-level stale sweep."))
        panels[f"CP, {scene}"] = curves
    return exp, tables, panels


def joint_grid(plan: PaperPlan, progress: Progress | None
               ) -> tuple[Experiment, dict, list, float]:
    """The NAV loss x bandwidth grid: (experiment, mean grid per method, bandwidth levels,
    median 95 % CI half-width of the cells)."""
    exp = Experiment("joint_grid")
    grids: dict[str, np.ndarray] = {m: np.full((len(JOINT_LOSSES), 11), np.nan)
                                    for m in ALL_METHODS}
    halves: list[float] = []
    bw = None
    for i, loss in enumerate(JOINT_LOSSES):
        res = _run(plan.base(tasks=("nav",), methods=ALL_METHODS, sweep=("bandwidth",),
                             channel=ChannelSettings(loss=loss)), progress, "joint grid")
        exp.seconds += res.seconds
        exp.episodes += len(res.episodes)
        exp.rows += _episode_rows(res, loss=loss)
        data = ReportData(res)
        for m in ALL_METHODS:
            c = data.curve("nav", m, "bandwidth")
            grids[m][i] = c.mean
            halves += [float(h) for h in c.ci95]
            bw = c.severity
    return exp, grids, list(bw), float(np.median(halves))


# ------------------------------------------------------------------------------ the command

def main_artifacts(main_dir: str, fig_dir: str, failures: bool, levels: tuple[int, ...]
                   ) -> tuple[dict, object, float, float]:
    """The main sweep's figures and (optionally) its failure analysis and figure.

    Runs in a second process: reads the main sweep back from ``main_dir`` (exact: floats are
    written with ``repr``).  Returns (figures, analysis or None, failure seconds, total
    seconds)."""
    from agentcomm.bench.results import load_results
    from agentcomm.report import failuremodes as FM
    from agentcomm.report.build import standard_figures

    t0 = time.perf_counter()
    res = load_results(Path(main_dir))
    data = ReportData(res)
    fa, t_fail = None, 0.0
    if failures:
        _, fa = FM.traced_bench(res.settings, levels=levels)
        t_fail = time.perf_counter() - t0
    figs = standard_figures(data, Path(fig_dir))
    if fa is not None:
        figs["failure_modes"] = FM.frequency_figure(fa, data.tasks, data.methods, data.dims,
                                                    Path(fig_dir))
    return figs, fa, t_fail, time.perf_counter() - t0


class SecondProcess:
    """A :func:`main_artifacts` call in a spawned process, or inline where that fails."""

    def __init__(self, args: tuple, parallel: bool) -> None:
        self.args, self.parallel, self._future, self._pool = args, parallel, None, None
        if parallel:
            try:
                import multiprocessing as mp
                from concurrent.futures import ProcessPoolExecutor

                self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
                self._future = self._pool.submit(main_artifacts, *args)
            except (OSError, RuntimeError, ValueError):
                self.parallel = False

    def result(self):
        if self._future is not None:
            try:
                return self._future.result()
            except Exception:  # noqa: BLE001 - a broken worker must not lose the report
                self.parallel = False
            finally:
                self._pool.shutdown()
        return main_artifacts(*self.args)


def _start_artifacts(plan: PaperPlan, main_dir: Path, fig_dir: Path) -> SecondProcess:
    return SecondProcess((str(main_dir), str(fig_dir), plan.failures, plan.failure_levels),
                plan.parallel)


def run_paper(plan: PaperPlan, out: Path, progress: Progress | None = None) -> Path:
    """Run everything and write ``out/report/report.md``; returns its path."""
    from agentcomm.report import failuremodes as FM

    t_all = time.perf_counter()
    out = Path(out)
    main_settings = plan.main()
    main = _run(main_settings, progress, "main sweep")
    write_results(main, out / "main")
    runtimes = [("main sweep (3 tasks x 5 methods x 6 dims x 11 levels)", len(main.episodes),
                 main.unique_episodes, main.seconds)]

    # The main sweep's figures and its traced failure-mode re-run go to a second process
    # while this one runs the other experiments (2 cores: about 10 s saved).
    fig_dir = out / "report" / "figures"
    job = _start_artifacts(plan, out / "main", fig_dir)

    r2 = []
    for dim, sev in std.R2_COMMON:
        if dim != "loss":
            continue
        res = _run(replace(main_settings, sweep=(), channel=ChannelSettings(loss=sev)),
                   progress, "R2 fixed conditions")
        write_results(res, out / f"r2-loss-{sev:g}")
        r2.append(res)
    ge_exp, ge_table = gilbert_elliott(plan, progress)
    bud_exp, bud_table = budgets(plan, progress)
    lam_exp, lam_tables, lam_panels = lambda_ablation(plan, progress)
    joint_exp, grids, bw, joint_half = joint_grid(plan, progress)
    for exp in (ge_exp, bud_exp, lam_exp, joint_exp):
        _write_rows(out / exp.name / "results.csv", exp.rows)
        runtimes.append((exp.name.replace("_", " "), exp.episodes, 0, exp.seconds))

    t_experiments = time.perf_counter() - t_all
    t_fig = time.perf_counter()
    if progress:
        progress(0, "figures and failure modes")
    figs, fa, t_fail, t_child = job.result()
    if fa is not None:
        runtimes.append((f"failure modes (traced re-run, levels {plan.failure_levels}; "
                         f"{'in parallel' if job.parallel else 'inline'})",
                         sum(r.n for r in fa.rows), fa.episodes, t_fail))
        if progress:
            progress(sum(r.n for r in fa.rows), "failure modes")
    runtimes.append((f"main-sweep figures ({'in parallel' if job.parallel else 'inline'})",
                     0, 0, t_child - t_fail))
    # ---------------------------------------------------------------- the report
    rep = Report(out / "report", "AgentComm-Bench: the published experiments, regenerated")
    data = ReportData(main)
    standard_sections(rep, data, figures=figs)
    if fa is not None:
        with_n(figs["failure_modes"], fa)
        rep.add(Section(
            "Failure modes",
            f"The main sweep's clean, middle and maximum levels (levels {plan.failure_levels}) "
            "re-run with traces and tagged by `agentcomm/failures.py` (the rules the MCAP "
            "analysis applies to recordings). `agentcomm report "
            f"{out / 'main'}` tabulates every level.",
            [figs["failure_modes"], *FM.summary_tables(fa, data.tasks, data.methods),
             FM.full_table(fa)]))
    sdata = ReportData(merge([main, *r2]))
    try:
        block = std.markdown(sdata, str(out / "main"))
        (rep.out / "standard.md").parent.mkdir(parents=True, exist_ok=True)
        (rep.out / "standard.md").write_text(block)
        for _, tb in std.tables(sdata):
            tb.name = f"standard_{tb.name}"
            tb.write(rep.tables_dir)
        rep.add(Section("Reporting standard R1-R5",
                        "The block `agentcomm report DIR --standard` writes, also saved as "
                        "[standard.md](standard.md) to paste into a paper.",
                        [_demote(block)]))
    except std.MissingConditions as exc:  # pragma: no cover - the paper runs all it needs
        rep.lacks.append(f"R1-R5: {exc}")
    rep.add(Section("Gilbert-Elliott bursty loss", items=[ge_table]))
    rep.add(Section("Bandwidth-normalized budgets", items=[bud_table]))
    lam_fig = line_panels(
        {k: {lab: v for lab, v in curves.items()} for k, curves in lam_panels.items()},
        "stale memory (steps)", "F1 (%)", rep.figures_dir, "lambda_ablation",
        "Lambda ablation on CP: mean F1 against stale memory for ResilientComm at each lambda "
        "and Full-Comm as reference, in the static scene SPEC.md §7 names, a dynamic scene "
        "(objects move, so stale content is wrong) and the dynamic scene with 50 % loss (so "
        f"buffered senders have different ages); {BAND}, n = {plan.episodes} episodes per "
        "point (the same seeds for every line). Lines that coincide exactly are drawn once "
        "with a combined legend entry; a y-axis that does not start at 0 is zoomed (break "
        "mark), and spans at least 10 points so that noise stays small.",
        styles={"Full-Comm (reference)": {**STYLES["full"], "linestyle": ":"}})
    rep.add(Section("Lambda ablation", items=[lam_fig, *lam_tables]))
    joint = value_heatmaps(
        {method_label(m): g for m, g in grids.items()}, [f"{100 * b:g}" for b in bw],
        [f"{100 * lo:g}" for lo in JOINT_LOSSES], "bandwidth reduction (%)", "packet loss (%)",
        "NAV under joint loss x bandwidth collapse: waypoints reached (%)",
        "waypoints reached (%)", rep.figures_dir, "joint_grid",
        "Joint grid on NAV: mean waypoints reached (%) per method, packet loss (rows) x "
        f"bandwidth collapse (columns), n = {plan.episodes} episodes per cell; cells printed "
        f"to {decimals(joint_half)} decimals, the precision the median 95 % CI half-width "
        f"({joint_half:.1f} points) supports. A method with the same value in every cell "
        "(No-Comm does not communicate) is named in the title instead of drawn; methods with "
        "identical grids share one panel (\"Full-Comm = Event-Triggered\").",
        digits=decimals(joint_half), drop_constant=True, merge_identical=True)
    joint_rows = []
    for m, g in grids.items():
        for i, lo in enumerate(JOINT_LOSSES):
            joint_rows.append([method_label(m), f"{100 * lo:g} %", *g[i]])
    joint_table = Table("joint_grid", "Joint grid, NAV: waypoints reached (%) by loss (rows) "
                        "and bandwidth reduction (columns)",
                        ["method", "loss", *[f"bw {100 * b:g} %" for b in bw]], joint_rows)
    rep.add(Section("Joint loss x bandwidth grid", items=[joint, joint_table]))
    t_fig = time.perf_counter() - t_fig
    runtimes.append(("all experiments (incl. writing their results)",
                     sum(r[1] for r in runtimes), 0, t_experiments))
    runtimes.append(("waiting for the second process, then the other figures", 0, 0, t_fig))
    total = time.perf_counter() - t_all
    runtimes.append(("`agentcomm paper` up to this table", 0, 0, total))
    from agentcomm.report.tables import runtime_table

    rt = runtime_table(runtimes)
    rt.note += (f" Main sweep: {len(main.episodes):,} episodes in {main.seconds:.1f} s "
                f"({main.episodes_per_second:,.0f} episodes/s).")
    rep.add(Section("Runtime", items=[rt]))
    pre = (f"Generated by `agentcomm paper --out {out} --episodes {plan.episodes}`: "
           f"{plan.episodes} episodes per condition, seeds {plan.seed}.."
           f"{plan.seed + plan.episodes - 1}. "
           f"Main sweep results: [`{out / 'main'}`](../main/results.csv); every experiment's "
           "episodes sit in a directory beside this report.")
    path = rep.write(pre)
    if plan.html:
        rep.write_html(pre)
    (out / "paper.json").write_text(json.dumps({
        "episodes": plan.episodes, "seed": plan.seed, "main_sweep_seconds": main.seconds,
        "main_sweep_episodes": len(main.episodes), "experiments_seconds": t_experiments,
        "figures_seconds": t_fig, "total_seconds": time.perf_counter() - t_all,
        "runtimes": [{"run": a, "episodes": b, "unique": c, "seconds": d}
                     for a, b, c, d in runtimes]}, indent=2) + "\n")
    return path


def _demote(markdown: str, by: int = 1) -> str:
    """Headings one level deeper, so a pasted block nests under a report section."""
    out = []
    for line in markdown.splitlines():
        if line.startswith("#"):
            line = "#" * by + line
        out.append(line)
    return "\n".join(out)
