"""``agentcomm bench``: the benchmark in process, and the summary every run prints.

The summary is what a first run shows: the table, then a few plain lines saying what the
numbers are, what the impairment did to each method, and what to run next.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import (
    OutputExistsError,
    check_output_dir,
    json_document,
    write_results,
)
from agentcomm.bench.sweep import BenchResults, Executor, run_bench
from agentcomm.cli import options as opt
from agentcomm.cli.output import err, fail, out, progress_bar
from agentcomm.methods import MethodRaised
from agentcomm.metrics import aurc
from agentcomm.paths import OutputPathError
from agentcomm.paths import check_output_dir as check_writable_dir
from agentcomm.settings import DIMENSIONS, SettingsError

#: What ``performance`` is, per task (the first line under every table).
MEASURES = {"nav": "% of waypoints reached", "search": "% of targets found",
            "cp": "F1 of the team's map, %"}


@contextmanager
def method_errors(debug: bool) -> Iterator[None]:
    """A user's method that raises is one line, ``method X raised in encode: ...`` (exit 2);
    the traceback only with ``--debug``."""
    try:
        yield
    except MethodRaised as exc:
        if debug:
            err.print_exception(show_locals=False)
        fail(str(exc) + ("" if debug else " (--debug shows the traceback)"))


def warn_unused_traces(settings: BenchSettings) -> None:
    """A trace that limits no link of a task is legal but probably a mistake: say so."""
    from agentcomm.api import unused_traces
    for warning in unused_traces(settings.channel, settings.tasks, settings.n_agents):
        err.print(f"[yellow]warning:[/] {escape(warning)}")


def settings_or_fail(what: opt.RunFlags, channel: opt.ChannelFlags,
                     debug: bool = False, in_process: bool = False) -> BenchSettings:
    """:func:`~agentcomm.cli.options.bench_settings`, or a one-line error and exit 2."""
    with method_errors(debug):
        try:
            return opt.bench_settings(what, channel, in_process)
        except (SettingsError, ValueError, TypeError) as exc:
            fail(str(exc))


@opt.flags(run=opt.BENCH_DEFAULTS, channel=True)
def bench(
    what: opt.RunFlags, channel: opt.ChannelFlags,
    out_dir: opt.Out = None, as_json: opt.Json = False,
    force: Annotated[bool, typer.Option(
        "--force", help="overwrite --out even if it holds a run with other settings",
        rich_help_panel=opt.OUTPUT_PANEL)] = False,
    debug: opt.Debug = False,
    cluster: Annotated[str | None, typer.Option(
        "--cluster", help="run the batches on this Dask scheduler (tcp://host:8786); needs "
                          "pip install 'agentcomm[cluster]'", rich_help_panel=opt.RUN_PANEL,
        show_default="off: in this process")] = None,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="run the batches on N local Dask worker processes (LocalCluster)",
        rich_help_panel=opt.RUN_PANEL, show_default="off: in this process")] = None,
) -> None:
    """Run the benchmark in process: tasks x methods x conditions x episodes (seconds)."""
    settings = settings_or_fail(what, channel, debug, in_process=True)
    sizes = tuple(what.agents or (4,))
    team = None
    if len(sizes) > 1:
        from agentcomm.bench.scaling import team_settings

        if as_json or out_dir is None:
            fail("several --agents write one directory per team size (OUT/agents-N/): give "
                 "--out DIR (and no --json)")
        try:
            team = team_settings(settings, sizes)
        except (SettingsError, ValueError) as exc:
            fail(str(exc))
    warn_unused_traces(settings)
    if out_dir is not None:
        from agentcomm.bench.scaling import subdir

        try:
            check_writable_dir(out_dir, "--out")
            for s in team or [settings]:
                check_output_dir(subdir(out_dir, s.n_agents) if team else out_dir, s, force)
        except (OutputPathError, OutputExistsError) as exc:
            fail(str(exc))
    with contextlib.ExitStack() as stack:
        executor = None
        if cluster is not None or workers is not None:
            from agentcomm.bench.cluster import DaskExecutor

            try:
                executor = stack.enter_context(DaskExecutor(cluster, workers))
            except SettingsError as exc:
                fail(str(exc))
            err.print(f"Dask: {executor.n_workers} workers")
        if team is not None:
            _scaling(team, out_dir, force, debug, executor)
            return
        with method_errors(debug):
            results = run_with_progress(settings, quiet=as_json, executor=executor)
    written = _write(results, out_dir, force) if out_dir is not None else []
    if as_json:
        sys.stdout.write(json.dumps(json_document(results)) + "\n")
    else:
        print_summary(results)
        explain(results, next_step=_next_bench(out_dir if written else None))
        err.print(f"{len(results.episodes)} episodes in {results.seconds:.2f} s "
                  f"({results.episodes_per_second:,.0f} episodes/s)")
    for p in written:
        err.print(f"wrote {p}")
    if out_dir is not None and not written:
        fail(f"could not write the result files to {out_dir} (see above); the results are "
             "printed above, nothing else was saved", 1)


def _scaling(team: list[BenchSettings], out_dir: Path, force: bool, debug: bool,
             executor: Executor | None) -> None:
    """A team-size scaling run: one ordinary run per ``--agents`` value (issue 14)."""
    from agentcomm.bench.scaling import write_scaling

    runs = []
    for s in team:
        with method_errors(debug):
            runs.append(run_with_progress(s, executor=executor))
        print_summary(runs[-1], title=f"agentcomm bench ({s.n_agents} agents)")
    try:
        written = write_scaling(runs, out_dir, force=force)
    except OSError as exc:
        fail(f"writing {out_dir}: {exc}", 1)
    for p in written:
        err.print(f"wrote {p}")
    err.print(f"next: agentcomm report {out_dir}   (performance and load against N)")


def _write(results: BenchResults, out_dir: Path, force: bool) -> list[Path]:
    """Write the result files; a failure here (disk full, directory removed meanwhile) is
    reported, and the caller still prints the results."""
    try:
        return write_results(results, out_dir, force=force)
    except OSError as exc:
        err.print(f"[bold red]error:[/] {escape(f'writing {out_dir}: {exc}')}")
        return []


def _next_bench(out_dir: Path | None) -> str:
    if out_dir is not None:
        return f"agentcomm report {out_dir}   (tables and figures of these results)"
    return ("add --out results/NAME to keep the result files, then "
            "agentcomm report results/NAME")


def run_with_progress(settings: BenchSettings, quiet: bool = False,
                      executor: Executor | None = None) -> BenchResults:
    n_cond = len(settings.conditions())
    total = len(settings.tasks) * len(settings.methods) * n_cond * settings.episodes
    with progress_bar(total, "episodes", quiet) as bar:
        job = bar.add_task("bench", total=total)

        def tick(n: int, label: str) -> None:
            bar.update(job, advance=n, description=label)

        results = run_bench(settings, progress=tick, executor=executor)
        bar.update(job, completed=total)
    return results


def _num(v: float, fmt: str = ".1f") -> str:
    return "n/a" if math.isnan(v) else format(v, fmt)


def print_summary(results: BenchResults, title: str = "agentcomm bench") -> None:
    """Fixed conditions: one row each.  Sweeps: one row per (task, method, dimension) with the
    clean and maximum-severity performance, NPD at maximum severity and AURC."""
    design = results.settings.design
    if not results.settings.sweep and design is None:
        t = Table(title=title)
        # The names never shrink (a narrow terminal cuts "resilient" to "resil…" otherwise);
        # the load columns' headers wrap instead.
        for c, key in (("task", "task"), ("method", "method"), ("condition", "condition")):
            width = max([len(c), *(len(str(getattr(s, key))) for s in results.summary)])
            t.add_column(c, min_width=width, no_wrap=True)
        for c in ("mean", "±ci95", "NPD %", "msgs", "kbit", "kB"):  # load: see explain()
            t.add_column(c, justify="right")
        for s in results.summary:
            t.add_row(s.task, s.method, s.condition, f"{s.mean:.1f}", _num(s.ci95),
                      "" if math.isnan(s.npd) else f"{s.npd:.1f}", f"{s.messages_per_step:.1f}",
                      f"{s.payload_bits_per_step / 1000:.1f}",
                      f"{s.wire_bytes_per_step / 1000:.1f}")
        out.print(t)
        return
    curves: dict[tuple, list] = defaultdict(list)
    for s in results.summary:
        if s.level is not None and s.impairment in DIMENSIONS:  # a design's joint cells: report
            curves[(s.task, s.method, s.impairment)].append(s)
    t = Table(title=f"{title}: robustness (mean performance, 11 severities)")
    for c in ("task", "method", "dimension", "P(0)", "P(max)", "NPD@max %", "AURC %"):
        t.add_column(c, justify="left" if c in ("task", "method", "dimension") else "right")
    for (task, method, dim), rows in curves.items():
        rows = sorted(rows, key=lambda r: r.level)
        sev = [r.severity for r in rows]
        perf = [r.mean for r in rows]
        area = aurc(sev, perf) if len(rows) > 1 and perf[0] > 0 else math.nan
        d = DIMENSIONS[dim]
        unit = "" if d.unit.startswith("fraction") else f" {d.unit}"
        t.add_row(task, method, f"{dim} 0-{d.maximum:g}{unit}",
                  f"{perf[0]:.1f}", f"{perf[-1]:.1f}",
                  "" if math.isnan(rows[-1].npd) else f"{rows[-1].npd:.1f}",
                  "" if math.isnan(area) else f"{area:.1f}")
    out.print(t)
    if design is not None:
        joint = sum(1 for s in results.summary if s.level is None)
        out.print(f"joint design: {joint:,} (task, method, joint condition) cells besides the "
                  "1-D axes above; `agentcomm report DIR` draws their interaction heatmaps")


def story(results: BenchResults) -> list[str]:
    """One line per task and impaired condition: what the impairment did to each method."""
    lines = []
    rows: dict[tuple[str, str], list] = defaultdict(list)
    for s in results.summary:
        if s.impairment != "clean":
            rows[(s.task, s.condition)].append(s)
    for (task, cond), ss in rows.items():
        parts = [f"{s.method}, which sends nothing, {s.mean:.1f}" if s.messages_per_step == 0
                 else f"{s.method} keeps {s.mean:.1f}"
                 + ("" if math.isnan(s.npd) else f" (NPD {s.npd:.0f} %)") for s in ss]
        lines.append(f"{task} under {cond}: " + "; ".join(parts))
    return lines


def explain(results: BenchResults, next_step: str, recording: str | None = None) -> None:
    """The plain lines under the table: what the numbers are, NPD, the recording, what next."""
    s = results.settings
    measures = "; ".join(f"{t}: {MEASURES.get(t, 'performance')}" for t in s.tasks)
    n = s.episodes
    ci = ("±ci95 is the half-width of its 95 % confidence interval" if n > 1
          else "a confidence interval needs at least 2 episodes (n/a here)")
    eps = f"{n} episode{'s' if n != 1 else ''} (seeds {s.seed}..{s.seed + n - 1})"
    curves = bool(s.sweep) or s.design is not None  # a design prints its 1-D axes as curves
    if curves:
        lines = [f"performance = {measures}; each a mean over {eps} per severity."]
    else:
        lines = [f"mean = {measures}; averaged over {eps}; {ci}."]
    if curves:
        lines.append("P(0) / P(max) = mean clean / at the dimension's worst severity; "
                     "NPD = how much of the clean score was lost, (P(0) - P) / P(0); "
                     "AURC = area under the robustness curve, % of the clean area.")
    else:
        lines.append("NPD = how much of the clean score was lost under the impairment, "
                     "(clean - impaired) / clean; msgs, kbit, kB = load per step (messages, "
                     "payload kilobits, wire kilobytes).")
        lines += story(results)
    if recording:
        lines.append(f"recording: {recording} (every copy sent, dropped and delivered)")
    lines.append(f"next: {next_step}")
    for line in lines:
        out.print(escape(line), highlight=False, soft_wrap=True)
    out.file.flush()  # before anything goes to stderr: the two streams often share a terminal


def register(app: typer.Typer) -> None:
    app.command()(bench)
