"""``agentcomm bench``: the benchmark in process, and the summary table every run prints."""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from agentcomm.bench.conditions import ALL_DIMENSIONS, ALL_METHODS, ALL_TASKS, BenchSettings, expand
from agentcomm.bench.results import check_output_dir, json_document, write_results
from agentcomm.bench.sweep import BenchResults, run_bench
from agentcomm.cli import options as opt
from agentcomm.cli.output import err, fail, out, progress_bar
from agentcomm.metrics import aurc
from agentcomm.settings import DIMENSIONS, ChannelSettings, SettingsError


@opt.with_channel
def bench(
    task: Annotated[list[str] | None, typer.Option(
        "--task", help="cp | nav | search | all (repeatable)")] = None,
    method: Annotated[list[str] | None, typer.Option(
        "--method", help="no-comm | full | compressed | event | resilient | all | "
                         "package.module:Class (repeatable)")] = None,
    sweep: Annotated[list[str] | None, typer.Option(
        "--sweep", help="latency | loss | bandwidth | async | stale | conflict | all "
                        "(repeatable): 11 severities each")] = None,
    channel: ChannelSettings = ChannelSettings(),
    episodes: opt.Episodes = 30, seed: opt.Seed = 42, agents: opt.Agents = 4,
    param: opt.Params = None, out_dir: opt.Out = None, as_json: opt.Json = False,
    force: Annotated[bool, typer.Option(
        "--force", help="overwrite --out even if it holds a run with other settings")] = False,
) -> None:
    """Run the benchmark in process: tasks x methods x conditions x episodes."""
    try:
        settings = BenchSettings(
            tasks=expand(task or ["all"], ALL_TASKS, "task"),
            methods=expand(method or ["all"], ALL_METHODS, "method", allow_custom=True),
            sweep=expand(sweep or [], ALL_DIMENSIONS, "sweep dimension"),
            channel=channel,
            episodes=episodes, seed=seed, n_agents=agents,
            method_params=opt.method_params(param))
        # Build every method once up front so a bad name or parameter fails before any work.
        from agentcomm.methods import make_method
        for m in settings.methods:
            make_method(m, **settings.method_params.get(m, {}))
        unknown = set(settings.method_params) - set(settings.methods)
        if unknown:
            raise SettingsError(f"--param names method(s) {sorted(unknown)} that are not run")
        if out_dir is not None:
            check_output_dir(out_dir, settings, force)
    except (SettingsError, ValueError, TypeError, FileExistsError) as exc:
        fail(str(exc))
    for warning in opt.unused_traces(settings.channel, settings.tasks, settings.n_agents):
        err.print(f"[yellow]warning:[/] {escape(warning)}")
    results = run_with_progress(settings, quiet=as_json)
    if out_dir is not None:
        for p in write_results(results, out_dir, force=force):
            err.print(f"wrote {p}")
    if as_json:
        sys.stdout.write(json.dumps(json_document(results)) + "\n")
        return
    print_summary(results)
    err.print(f"{len(results.episodes)} episodes in {results.seconds:.2f} s "
              f"({results.episodes_per_second:,.0f} episodes/s)")


def run_with_progress(settings: BenchSettings, quiet: bool = False) -> BenchResults:
    n_cond = len(settings.conditions())
    total = len(settings.tasks) * len(settings.methods) * n_cond * settings.episodes
    with progress_bar(total, "episodes", quiet) as bar:
        job = bar.add_task("bench", total=total)
        scale = {"v": 1.0}

        def tick(n: int, label: str) -> None:
            bar.update(job, advance=n * scale["v"], description=label)

        results = run_bench(settings, progress=tick)
        bar.update(job, completed=total)
    return results


def print_summary(results: BenchResults, title: str = "agentcomm bench") -> None:
    """Fixed conditions: one row each.  Sweeps: one row per (task, method, dimension) with the
    clean and maximum-severity performance, NPD at maximum severity and AURC."""
    if not results.settings.sweep:
        t = Table(title=title)
        for c in ("task", "method", "condition", "mean", "±ci95", "NPD %", "msgs/step",
                  "payload bits/step", "wire bytes/step"):
            t.add_column(c, justify="right" if c not in ("task", "method", "condition") else "left")
        for s in results.summary:
            t.add_row(s.task, s.method, s.condition, f"{s.mean:.1f}", f"{s.ci95:.1f}",
                      "" if math.isnan(s.npd) else f"{s.npd:.1f}", f"{s.messages_per_step:.1f}",
                      f"{s.payload_bits_per_step:,.0f}", f"{s.wire_bytes_per_step:,.0f}")
        out.print(t)
        return
    curves: dict[tuple, list] = defaultdict(list)
    for s in results.summary:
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


def register(app: typer.Typer) -> None:
    app.command()(bench)
