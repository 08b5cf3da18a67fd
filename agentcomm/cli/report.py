"""``agentcomm report`` and ``agentcomm paper``: tables and figures from results."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from agentcomm.cli.bench import run_with_progress
from agentcomm.cli.output import err, fail, progress_bar
from agentcomm.cli.output import out as stdout
from agentcomm.paths import OutputPathError, check_output_dir


def register(app: typer.Typer) -> None:
    app.command("report")(report)
    app.command("paper")(paper)


def report(
    directory: Annotated[Path, typer.Argument(help="a `agentcomm bench --out` directory")],
    standard: Annotated[bool, typer.Option(
        "--standard", help="write only the R1-R5 reporting block (docs/report.md)")] = False,
    with_dirs: Annotated[list[Path] | None, typer.Option(
        "--with", help="more bench directories to merge in (e.g. the fixed conditions R2 "
                       "needs); repeatable")] = None,
    run_missing: Annotated[bool, typer.Option(
        "--run-missing", help="with --standard: run the fixed conditions R2 needs that the "
                              "results lack (in process, seconds)")] = False,
    failures: Annotated[bool, typer.Option(
        "--failures/--no-failures", help="re-run episodes with traces and tabulate failure "
                                         "modes")] = True,
    out: Annotated[Path | None, typer.Option(
        "--out", help="report directory (default DIR/report)")] = None,
    html: Annotated[bool, typer.Option(
        "--html", help="also write report.html: one self-contained page (figures embedded, "
                       "tables sortable) that opens in any browser")] = False,
) -> None:
    """Tables (Markdown, CSV, LaTeX), figures (PNG, SVG) and report.md from bench results."""
    from agentcomm.bench.results import load_results
    from agentcomm.bench.scaling import is_scaling_dir
    from agentcomm.report import standard as std
    from agentcomm.report.build import Report, describe, merge, runtime_rows, standard_sections
    from agentcomm.report.data import ReportData

    if is_scaling_dir(directory):  # `bench --agents A --agents B --out DIR` (issue 14)
        from agentcomm.report.scaling import write_scaling_report

        try:
            path = write_scaling_report(directory, out)
        except (FileNotFoundError, ValueError, KeyError) as exc:
            fail(str(exc))
        err.print(f"wrote {path}")
        return
    dirs = [directory, *(with_dirs or [])]
    loaded = []
    for d in dirs:
        if not d.is_dir():
            fail(f"{d} is not a directory; give the --out directory of `agentcomm bench`")
        try:
            loaded.append(load_results(d))
        except (FileNotFoundError, ValueError, KeyError) as exc:
            fail(str(exc))
    if not loaded[0].episodes:
        fail(f"{directory}/results.csv holds no episodes; re-run `agentcomm bench ... "
                 f"--out {directory}`")
    results = merge(loaded)
    target = out or directory / "report"
    try:  # before any work: a report that cannot be written is refused now
        check_output_dir(target, "report directory (--out)")
    except OutputPathError as exc:
        fail(str(exc))
    if standard and html:
        fail("--html writes the full report; drop --standard (the R1-R5 block is Markdown to "
             "paste) or drop --html")
    if standard:
        data = ReportData(results)
        if run_missing:
            extra = _run_needs(data, std.needs(data), target / "standard-runs")
            if extra:
                results = merge([results, *extra])
                data = ReportData(results)
        try:
            text = std.markdown(data, str(directory))
        except std.MissingConditions as exc:
            lines = "\n".join(f"  - {m}" for m in exc.missing)
            cmds = "\n".join(f"  {c}" for c in exc.commands)
            fail(f"the R1-R5 block needs conditions {directory} does not hold:\n{lines}\n"
                     f"produce them with:\n{cmds}\nthen `agentcomm report {directory} --standard "
                     f"--with <each out dir>`, or let `agentcomm report {directory} --standard "
                     "--run-missing` run them")
        target.mkdir(parents=True, exist_ok=True)
        path = target / "standard.md"
        path.write_text(text)
        for _heading, table in std.tables(data):
            table.write(target / "tables")
        err.print(f"wrote {path}")
        stdout.print(text, markup=False, highlight=False)
        return

    started = time.perf_counter()
    data = ReportData(results)
    fa = None
    rep = Report(target, "AgentComm-Bench report")
    figs = None
    if failures:
        # The sweep's figures render in a second process while this one re-runs the episodes
        # with traces (only for a single directory: the second process reads it from disk).
        from agentcomm.report.paper import SecondProcess

        job = SecondProcess((str(directory), str(rep.figures_dir), False, ()),
                   parallel=not with_dirs and data.has_sweep)
        try:
            fa = _failures_with_progress(results)
        except (ValueError, TypeError, ImportError) as exc:
            err.print(f"[yellow]note:[/] failure modes skipped: cannot re-run the episodes "
                          f"({exc}); use --no-failures to silence this")
        if job.parallel:
            figs = job.result()[0]
    standard_sections(rep, data, failures=fa, runtimes=runtime_rows(directory, results),
                      figures=figs)
    path = rep.write(describe(results, str(directory)))
    if html:
        err.print(f"wrote {rep.write_html(describe(results, str(directory)))}")
    err.print(f"wrote {path} ({time.perf_counter() - started:.1f} s)")
    for x in rep.lacks:
        err.print(f"[yellow]note:[/] {x}")


def _failures_with_progress(results):
    from agentcomm.report.failuremodes import analyse

    s = results.settings
    total = len(s.tasks) * len(s.methods) * len(s.conditions()) * s.episodes
    with progress_bar(total, "episodes (traced)") as bar:
        job = bar.add_task("failure modes", total=total)
        fa = analyse(results, progress=lambda n, label: bar.update(job, advance=n,
                                                                    description=label))
        bar.update(job, completed=total)
    return fa


def _run_needs(data, needs, out_root: Path):
    from dataclasses import replace

    from agentcomm.bench.results import write_results
    from agentcomm.settings import DIMENSIONS

    base = data.results.settings
    out = []
    for n in needs:
        field = DIMENSIONS[n.dim].field
        sev = int(n.severity) if DIMENSIONS[n.dim].integer else float(n.severity)
        settings = replace(base, tasks=n.tasks, methods=tuple(data.methods), sweep=(),
                           channel=replace(base.channel, **{field: sev}))
        res = run_with_progress(settings)
        write_results(res, out_root / n.slug)
        err.print(f"ran {n.slug}: {len(res.episodes)} episodes in {res.seconds:.2f} s "
                      f"-> {out_root / n.slug}")
        out.append(res)
    return out


def paper(
    out: Annotated[Path, typer.Option("--out", help="output directory")] = Path("results/paper"),
    episodes: Annotated[int, typer.Option("--episodes", help="episodes per condition")] = 30,
    seed: Annotated[int, typer.Option("--seed", help="episode e uses seed SEED + e")] = 42,
    failures: Annotated[bool, typer.Option(
        "--failures/--no-failures", help="tabulate failure modes of the main sweep")] = True,
    html: Annotated[bool, typer.Option(
        "--html", help="also write OUT/report/report.html: one self-contained page")] = False,
) -> None:
    """Run every published experiment (docs/report.md); one report: OUT/report/report.md."""
    from agentcomm.report.paper import PaperPlan, run_paper
    from agentcomm.settings import SettingsError

    try:
        plan = PaperPlan(episodes=episodes, seed=seed, failures=failures, html=html)
        check_output_dir(out, "--out")
    except (SettingsError, ValueError, OutputPathError) as exc:
        fail(str(exc))
    started = time.perf_counter()
    with progress_bar(plan.total_episodes(), "episodes") as bar:
        job = bar.add_task("paper", total=plan.total_episodes())

        def tick(n: int, label: str) -> None:
            bar.update(job, advance=n, description=label)

        path = run_paper(plan, out, progress=tick)
        bar.update(job, completed=plan.total_episodes())
    err.print(f"wrote {path} ({time.perf_counter() - started:.1f} s in total)")
