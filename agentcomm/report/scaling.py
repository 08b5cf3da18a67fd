"""Team-size scaling in a report: performance, messages and payload bits per step against the
number of agents N, per task and method (a ``bench --agents ... --agents ...`` directory)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from agentcomm.bench.sweep import BenchResults
from agentcomm.report.data import PERF_LABELS, method_label, task_label
from agentcomm.report.figures import Figure, plt, save, style
from agentcomm.report.tables import Table


def _series(results: list[BenchResults], task: str, pick) -> dict[str, tuple[list, list]]:
    """method -> (N values, mean of ``pick(summary rows)``) over the team sizes."""
    out: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
    for res in results:
        rows: dict[str, list] = defaultdict(list)
        for s in res.summary:
            if s.task == task:
                rows[s.method].append(s)
        for method, rs in rows.items():
            v = pick(rs)
            if v is not None:
                out[method][0].append(res.settings.n_agents)
                out[method][1].append(v)
    return out


def _clean(rs):
    c = [s for s in rs if s.condition == "clean"]
    return c[0] if c else None


def _impaired_mean(rs):
    imp = [s.mean for s in rs if s.condition != "clean"]
    return float(np.mean(imp)) if imp else None


def scaling_figure(results: list[BenchResults], fig_dir: Path, task: str) -> Figure:
    name = f"scaling_{task}"
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    perf_clean = _series(results, task, lambda rs: _clean(rs).mean if _clean(rs) else None)
    perf_imp = _series(results, task, _impaired_mean)
    msgs = _series(results, task, lambda rs: _clean(rs).messages_per_step if _clean(rs)
                   else None)
    bits = _series(results, task, lambda rs: _clean(rs).payload_bits_per_step if _clean(rs)
                   else None)
    for i, method in enumerate(perf_clean):
        st = style(method, i)
        if method == "adaptive":  # not one of the published methods' styles
            st.update(color="#CC79A7", marker="v")
        ns, ys = perf_clean[method]
        axes[0].plot(ns, ys, label=f"{method_label(method)} (clean)", **st)
        if method in perf_imp and perf_imp[method][0]:
            st2 = dict(st, linestyle="--", alpha=0.6)
            axes[0].plot(*perf_imp[method], label=f"{method_label(method)} (impaired, mean)",
                         **st2)
        axes[1].plot(*msgs[method], **st)
        axes[2].plot(*bits[method], **st)
    for ax, ylabel in zip(axes, (PERF_LABELS.get(task, "performance (%)"), "messages per step",
                                 "payload bits per step"), strict=True):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("agents N")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ns = sorted({r.settings.n_agents for r in results})
        ax.set_xticks(ns, [str(n) for n in ns])
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{task_label(task)}: team-size scaling", fontsize=11)
    fig.tight_layout()
    paths = save(fig, fig_dir, name)
    return Figure(name, f"{task_label(task)}: performance (solid: clean; dashed: mean over the "
                  "run's impaired conditions), messages and payload bits per step (all links, "
                  "clean) against the number of agents.", paths)


def scaling_table(results: list[BenchResults]) -> Table:
    rows = []
    for res in results:
        by: dict[tuple[str, str], list] = defaultdict(list)
        for s in res.summary:
            by[(s.task, s.method)].append(s)
        for (task, method), rs in by.items():
            c = _clean(rs)
            if c is not None:
                rows.append([task_label(task), method_label(method), res.settings.n_agents,
                             c.mean, c.ci95, c.messages_per_step, c.payload_bits_per_step])
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    return Table("scaling", "Team-size scaling, clean channel",
                 ["task", "method", "N", "mean", "±ci95", "messages/step", "payload bits/step"],
                 rows, formats={"N": "d", "messages/step": ".1f", "payload bits/step": ",.0f"})


def write_scaling_report(directory: Path, out: Path | None = None) -> Path:
    """``report.md`` with one scaling figure per task and the table, from a scaling dir."""
    from agentcomm.bench.scaling import load_scaling
    from agentcomm.report.build import Report, Section

    results = load_scaling(directory)
    rep = Report(Path(out or Path(directory) / "report"), "AgentComm-Bench: team-size scaling")
    tasks = list(dict.fromkeys(s.task for r in results for s in r.summary))
    sec = rep.add(Section("Team-size scaling", "Each N is an ordinary run "
                          "(`agents-N/`); docs/beyond.md states how the tasks generalise "
                          "beyond 4 agents."))
    for t in tasks:
        sec.items.append(scaling_figure(results, rep.figures_dir, t))
    sec.items.append(scaling_table(results))
    sizes = ", ".join(str(r.settings.n_agents) for r in results)
    return rep.write(f"Source: `{directory}`; team sizes {sizes}.")
