"""Assemble a report directory: ``report.md`` linking every table (md/csv/tex) and figure
(png/svg) written under ``tables/`` and ``figures/``.

:class:`Report` collects sections in order; :func:`standard_sections` holds the sections of any
benchmark results (what ``agentcomm report DIR`` writes); ``agentcomm paper`` adds its
experiments' sections to the same :class:`Report`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agentcomm.bench.sweep import BenchResults, summarize_records
from agentcomm.report import figures as F
from agentcomm.report import tables as T
from agentcomm.report.data import ReportData, task_label
from agentcomm.report.figures import Figure
from agentcomm.report.tables import Table


@dataclass
class Section:
    heading: str
    text: str = ""
    items: list[Table | Figure | str] = field(default_factory=list)
    level: int = 2


class Report:
    """Sections written to ``out/report.md``, tables under ``tables/``, figures under
    ``figures/``."""

    def __init__(self, out: Path, title: str) -> None:
        self.out = Path(out)
        self.title = title
        self.sections: list[Section] = []
        self.tables_dir = self.out / "tables"
        self.figures_dir = self.out / "figures"
        self.lacks: list[str] = []

    def add(self, section: Section) -> Section:
        self.sections.append(section)
        return section

    def write(self, preamble: str = "") -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        lines = [f"# {self.title}\n"]
        if preamble:
            lines.append(preamble.rstrip() + "\n")
        toc = [s for s in self.sections if s.level == 2]
        if len(toc) > 2:
            lines.append("Contents: " + " · ".join(
                f"[{s.heading}](#{_anchor(s.heading)})" for s in toc) + "\n")
        for s in self.sections:
            lines.append(f"{'#' * s.level} {s.heading}\n")
            if s.text:
                lines.append(s.text.rstrip() + "\n")
            for item in s.items:
                lines.append(self._item(item))
        if self.lacks:
            lines.append("## What this report lacks\n")
            lines += [f"- {x}" for x in self.lacks]
            lines.append("")
        path = self.out / "report.md"
        path.write_text("\n".join(lines).rstrip() + "\n")
        return path

    def write_html(self, preamble: str = "") -> Path:
        """``out/report.html``: the same sections as one self-contained page (figures inline,
        tables sortable); see :mod:`agentcomm.report.html`.  Writes the table files too, so
        that its links resolve."""
        from agentcomm.report import html

        self.out.mkdir(parents=True, exist_ok=True)
        for s in self.sections:
            for item in s.items:
                if isinstance(item, Table):
                    item.write(self.tables_dir)
        path = self.out / "report.html"
        path.write_text(html.page(self, preamble), encoding="utf-8")
        return path

    def _item(self, item: Table | Figure | str) -> str:
        if isinstance(item, str):
            return item.rstrip() + "\n"
        if isinstance(item, Table):
            item.write(self.tables_dir)
            links = " · ".join(f"[{ext}](tables/{item.name}.{ext})"
                               for ext in ("md", "csv", "tex"))
            if not item.inline:
                return (f"**{item.title}** ({links}): {len(item.rows):,} rows, not repeated "
                        "here.\n")
            return f"**{item.title}** ({links})\n\n{item.markdown()}"
        text = f"**Figure: {item.name}.** {item.caption}"
        for m in item.missing:
            self.lacks.append(f"figure `{item.name}`: {m}")
        if item.png is None:
            return text + f"\n\n*Not drawn: {'; '.join(item.missing)}.*\n"
        rel = item.png.relative_to(self.out)
        svg = rel.with_suffix(".svg")
        extra = f"\n\n*Lacks: {'; '.join(item.missing)}.*" if item.missing else ""
        return f"![{item.name}]({rel.as_posix()})\n\n{text} ([svg]({svg.as_posix()})){extra}\n"


def _anchor(heading: str) -> str:
    return "".join(ch for ch in heading.lower().replace(" ", "-")
                   if ch.isalnum() or ch in "-_")


def merge(results: Sequence[BenchResults]) -> BenchResults:
    """Several result sets as one (episodes deduplicated by task, method, condition, seed)."""
    if len(results) == 1:
        return results[0]
    seen, episodes = set(), []
    for r in results:
        for e in r.episodes:
            key = (e.task, e.method, e.impairment, e.level, e.condition, e.seed)
            if key not in seen:
                seen.add(key)
                episodes.append(e)
    base = results[0]
    return BenchResults(base.settings, episodes, summarize_records(episodes),
                        sum(r.seconds for r in results))


def standard_figures(data: ReportData, fig_dir: Path) -> dict[str, Figure]:
    """Render the figures of :func:`standard_sections` (a sweep's figures; none without one)."""
    if not data.has_sweep:
        return {}
    figs = {f"robustness_{t}": F.robustness_curves(data, fig_dir, t) for t in data.tasks}
    figs["npd_heatmap"] = F.npd_heatmap(data, fig_dir)
    figs["rank_plot"] = F.rank_plot(data, fig_dir)
    figs["radar"] = F.sensitivity_radar(data, fig_dir)
    return figs


def standard_sections(report: Report, data: ReportData, *, failures=None,
                      runtimes: Sequence[tuple[str, int, int, float]] = (),
                      figures: dict[str, Figure] | None = None) -> None:
    """The sections every results directory gets (figures and tables of SPEC.md §6-§7).

    ``figures`` are already rendered ones (from :func:`standard_figures`, possibly in another
    process); missing ones are rendered here."""
    figs = dict(figures or {})
    missing = {"robustness_" + t for t in data.tasks} | {"npd_heatmap", "rank_plot", "radar"}
    if data.has_sweep and not missing <= set(figs):
        figs = {**standard_figures(data, report.figures_dir), **figs}
    clean = T.clean_table(data)
    if clean:
        report.add(Section("Clean performance", items=[clean]))
    else:
        report.lacks.append("clean table: no clean condition in the results")
    if data.has_sweep:
        sec = report.add(Section(
            "Robustness curves", "Mean performance against severity with 95 % CI error bars "
            "(Student t over episodes); severity in each dimension's own unit (fractions in "
            "%). Methods that behave identically under a dimension are drawn once, with a "
            "combined legend entry."))
        for t in data.tasks:
            sec.items.append(figs[f"robustness_{t}"])
        curves = T.curves_table(data)
        if curves:
            sec.items.append(curves)
        report.add(Section("NPD at maximum severity", items=[
            figs["npd_heatmap"], T.npd_max_table(data)]))
        mean = T.mean_npd_table(data)
        report.add(Section("Mean NPD", items=[mean] if mean else []))
        report.add(Section("Area under the robustness curve", items=[T.aurc_table(data)]))
        sec = report.add(Section("Rank stability", items=[figs["rank_plot"]]))
        for tb in (T.rank_table(data), T.overall_tau_table(data)):
            if tb:
                sec.items.append(tb)
        report.add(Section("Sensitivity radar", items=[figs["radar"]]))
    else:
        report.lacks.append("robustness curves, NPD heatmap, AURC, rank plot and radar: the "
                            "results hold no sweep (run `agentcomm bench ... --sweep all`)")
    cond = T.conditions_table(data)
    if cond:
        report.add(Section("Fixed conditions", items=[cond]))
    load = T.load_table(data)
    if load:
        report.add(Section("Communication load", items=[load]))
    if failures is not None:
        from agentcomm.report import failuremodes as FM

        ffig = figs.get("failure_modes") or FM.frequency_figure(
            failures, data.tasks, data.methods, data.dims, report.figures_dir)
        with_n(ffig, failures)
        items: list = [ffig,
                       *FM.summary_tables(failures, data.tasks, data.methods),
                       FM.full_table(failures)]
        text = (f"Every episode re-run with traces ({failures.episodes:,} unique episodes) and "
                "tagged by `agentcomm/failures.py`, the same rules the MCAP analysis applies "
                "to recordings. The per-condition table covers every condition; the per-task "
                "tables show clean and maximum severity.")
        if failures.mismatched:
            text += (f"\n\n**Warning:** {failures.mismatched} re-run episodes scored differently "
                     "from results.csv: the results were written by different code or settings.")
        report.add(Section("Failure modes", text, items))
    # --- hook: joint designs (issue 14), drawn by agentcomm/report/joint.py ---------------
    if data.results.settings.design is not None:
        from agentcomm.report.joint import joint_sections

        joint_sections(report, data.results)
    # --- end of hook ------------------------------------------------------------------------
    rt = T.runtime_table(runtimes)
    if rt:
        report.add(Section("Runtime", items=[rt]))


def with_n(fig: Figure, failures) -> None:
    """Append the episodes per cell to the failure-mode figure's caption (once)."""
    ns = sorted({r.n for r in failures.rows})
    if ns and " episodes per cell" not in fig.caption:
        n = f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
        fig.caption += f" n = {n} episodes per cell."


def describe(results: BenchResults, source: str) -> str:
    s = results.settings
    ch = s.channel.label()
    lines = [f"Source: `{source}`. Tasks: {', '.join(task_label(t) for t in s.tasks)}; "
             f"methods: {', '.join(s.methods)}; sweep: {', '.join(s.sweep) or 'none'}; "
             f"fixed channel: {ch}; {s.episodes} episodes per condition (seeds {s.seed}.."
             f"{s.seed + s.episodes - 1}); {s.n_agents} agents."]
    if s.method_params:
        lines.append(f"Method parameters: `{json.dumps(s.method_params)}`.")
    lines.append(f"{len(results.episodes):,} episodes.")
    return " ".join(lines)


def runtime_rows(directory: Path, results: BenchResults) -> list[tuple[str, int, int, float]]:
    rt = directory / "runtime.json"
    if rt.exists():
        d = json.loads(rt.read_text())
        return [("bench (from runtime.json)", int(d.get("episodes", len(results.episodes))),
                 int(d.get("unique_episodes", 0)), float(d.get("seconds", math.nan)))]
    return []
