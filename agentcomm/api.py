"""The Python API, for notebooks and scripts: the benchmark with the CLI's settings, results
as tables, and the figures of one result set (docs/api.md).

>>> from agentcomm import api
>>> res = api.bench(task="search", method=["full", "resilient", "no-comm"], loss=0.8)
>>> res.summary          # a pandas DataFrame when pandas is installed, else a dict of columns
>>> res.figures("fig")   # PNG and SVG files; res.plot() gives a matplotlib Figure

:func:`settings` is the one way from options to a validated
:class:`~agentcomm.bench.conditions.BenchSettings`: ``agentcomm bench`` / ``up`` / ``env``
call it with their flags (``agentcomm.cli.options``), so a keyword here means what the flag
of the same name means there (``--latency-ms`` is ``latency_ms``, ``--param`` is ``param``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from agentcomm.bench.conditions import (
    ALL_DIMENSIONS,
    ALL_METHODS,
    ALL_TASKS,
    EXTRA_METHODS,
    BenchSettings,
    expand,
)
from agentcomm.bench.sweep import BenchResults, run_bench
from agentcomm.settings import ChannelSettings, SettingsError

__all__ = ["Results", "SettingsError", "bench", "channel_settings", "load", "settings",
           "table"]

Names = str | Sequence[str]


# --- settings -------------------------------------------------------------------------------------

def _names(value: Names | None) -> tuple[str, ...]:
    if value is None:
        return ()
    return (value,) if isinstance(value, str) else tuple(value)


def parse_value(text: str) -> Any:
    """A ``--param`` value: none/null, true/false, an int, a float, else the text."""
    low = text.lower()
    if low in ("none", "null"):
        return None
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def method_params(items: Iterable[str] | Mapping[str, Mapping[str, Any]] | None
                  ) -> dict[str, dict[str, Any]]:
    """``["resilient.lambda=0.5"]`` (the CLI's form) or ``{"resilient": {"lambda": 0.5}}``
    -> ``{"resilient": {"lambda": 0.5}}``."""
    if isinstance(items, Mapping):
        return {str(m): dict(p) for m, p in items.items()}
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        key, eq, value = item.partition("=")
        method, dot, name = key.rpartition(".")
        if not eq or not dot or not method or not name:
            raise SettingsError(f"--param {item!r} must look like METHOD.KEY=VALUE, "
                                "e.g. resilient.lambda=0.5")
        out.setdefault(method, {})[name] = parse_value(value)
    return out


def channel_settings(sweep: Names | None = None, **channel: Any) -> ChannelSettings:
    """A validated channel from the impairment options (``loss=0.8``, ``burst=0.5``, ...);
    ``sweep`` names swept dimensions (a swept loss is what ``burst`` shapes).  The channel
    models take their text forms too: ``gemodel="0.05,0.3"``, ``trace_up=Path(...)``,
    ``schedule=Path(...)`` (files are read and parsed here)."""
    known = {f.name for f in fields(ChannelSettings)}
    unknown = set(channel) - known
    if unknown:
        raise SettingsError(f"unknown channel option(s) {', '.join(sorted(unknown))}; "
                            f"known: {', '.join(sorted(known))}")
    result = ChannelSettings(**_parsed_models({k: v for k, v in channel.items()
                                               if v is not None}))
    if result.burst is not None and result.loss == 0.0 and "loss" not in _names(sweep):
        raise SettingsError(f"--burst {result.burst} shapes the loss of --loss, which is 0: "
                            "give --loss too (e.g. --loss 0.3 --burst 0.5)")
    return result


def channel_values(**channel: Any) -> dict[str, Any]:
    """Channel options in the form :class:`ChannelSettings` holds (netem lists and trace
    files parsed), unvalidated: what a live change (``agentcomm ctl set``) sets."""
    return _parsed_models(channel)


def _parsed_models(values: dict[str, Any]) -> dict[str, Any]:
    """The channel models' text forms (a netem parameter list, a trace or schedule file) as
    the values :class:`ChannelSettings` holds; anything else unchanged."""
    out = dict(values)
    for name in ("gemodel", "loss_state"):
        if isinstance(out.get(name), str):
            out[name] = _fractions(out[name], "--" + name.replace("_", "-"))
    for name in ("trace_up", "trace_down"):
        if name in out and not isinstance(out[name], tuple):
            from agentcomm.channel.trace import parse_trace
            flag = "--" + name.replace("_", "-")
            out[name] = parse_trace(_read(out[name], flag), f"{flag} {out[name]}")
    if "schedule" in out and not isinstance(out["schedule"], tuple):
        from agentcomm.channel.schedule import parse_schedule
        path = Path(out["schedule"])
        fmt = "yaml" if path.suffix.lower() in (".yaml", ".yml") else "toml"
        step_ms = out.get("step_ms", ChannelSettings().step_ms)
        out["schedule"] = parse_schedule(_read(path, "--schedule"), step_ms, fmt)
    return out


def _fractions(text: str, flag: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.replace(" ", "").split(",") if x != "")
    except ValueError:
        raise SettingsError(f"{flag} takes comma-separated fractions, e.g. 0.05,0.3, got "
                            f"{text!r}") from None


def _read(path: Any, flag: str) -> str:
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise SettingsError(f"{flag} {path}: cannot read it ({exc.strerror or exc})") from None


def unused_traces(channel: ChannelSettings, tasks: Sequence[str], n_agents: int) -> list[str]:
    """Warnings for a trace that no link of a task uses (``--trace-up`` on NAV, whose only
    sender is the coordinator): the run is valid, but probably not what the user meant."""
    from agentcomm.tasks import make_task
    from agentcomm.wire import COORDINATOR

    out = []
    for name in tasks:
        senders = set(make_task(name, n_agents=n_agents).topology.link_sender)
        if channel.trace_up is not None and senders <= {COORDINATOR}:
            out.append(f"--trace-up limits the links agents send on, and {name} has none (its "
                       "coordinator sends): use --trace-down for the coordinator's links")
        if channel.trace_down is not None and COORDINATOR not in senders:
            out.append(f"--trace-down limits the coordinator's links, and {name} has none "
                       "(agents send to each other): use --trace-up")
    return out


def settings(*, task: Names = "all", method: Names = "all", sweep: Names | None = None,
             episodes: int = 30, seed: int = 42, agents: int = 4,
             param: Iterable[str] | Mapping[str, Mapping[str, Any]] | None = None,
             policy: str = "scripted", grid: Names | None = None, sample: str | None = None,
             **channel: Any) -> BenchSettings:
    """Validated settings of a run, exactly as the CLI builds them (raises
    :class:`SettingsError` naming the option and the fix).

    Names resolve ``all``; every method is built once with its parameters, so a bad name or
    parameter, or a user method whose ``__init__`` raises, fails here before any work; a
    ``param`` for a method that does not run is refused.  ``policy`` (issue 17) is loaded
    and acts once in every task, so a policy that cannot act there fails here too.
    ``grid`` / ``sample`` make a joint design (``grid="loss,bandwidth"``,
    ``sample="lhs:200"``; agentcomm.bench.designs).
    """
    from agentcomm.bench.designs import parse_design

    swept = expand(_names(sweep), ALL_DIMENSIONS, "sweep dimension")
    result = BenchSettings(
        tasks=expand(_names(task), ALL_TASKS, "task"),
        methods=expand(_names(method), ALL_METHODS, "method", allow_custom=True,
                       extra=EXTRA_METHODS),
        sweep=swept, channel=channel_settings(swept, **channel), episodes=episodes, seed=seed,
        n_agents=agents, method_params=method_params(param), policy=policy,
        design=parse_design(list(_names(grid)), sample, seed))
    unknown = set(result.method_params) - set(result.methods)
    if unknown:
        raise SettingsError(f"--param names method(s) {', '.join(sorted(unknown))} that are not "
                            f"run (running: {', '.join(result.methods)})")
    from agentcomm.methods import make_method
    for m in result.methods:
        make_method(m, **result.method_params.get(m, {}))
    # issue 17: the policy acts once in each task, so one made for another task fails here
    from agentcomm.tasks import make_task
    from agentcomm.tasks.policy import make_policy, probe_policy
    pol = make_policy(policy)
    for t in result.tasks:
        probe_policy(pol, make_task(t, n_agents=result.n_agents))
    return result


# --- results --------------------------------------------------------------------------------------

def _pandas() -> Any:
    try:
        import pandas
    except ImportError:
        return None
    return pandas


def columns(records: Sequence[Any]) -> dict[str, list[Any]]:
    """Records (frozen dataclasses) as a dict of columns; NaN stays NaN."""
    if not records:
        return {}
    names = [f.name for f in fields(records[0])]
    return {n: [getattr(r, n) for r in records] for n in names}


def table(records: Sequence[Any]) -> Any:
    """A pandas DataFrame of the records if pandas is installed, else a dict of columns
    (``{"mean": [...], ...}``), which any DataFrame library and matplotlib take as is."""
    pd = _pandas()
    cols = columns(records)
    return pd.DataFrame(cols) if pd is not None else cols


@dataclass(frozen=True)
class Results:
    """One result set: the settings, every episode and the summary per condition."""

    raw: BenchResults

    @property
    def settings(self) -> BenchSettings:
        return self.raw.settings

    @property
    def episodes(self) -> Any:
        """One row per episode (``results.csv``): a DataFrame, or a dict of columns."""
        return table(self.raw.episodes)

    @property
    def summary(self) -> Any:
        """One row per (task, method, condition) (``summary.csv``): mean, std, ci95 (NaN
        below 2 episodes), NPD %, load.  A DataFrame, or a dict of columns."""
        return table(self.raw.summary)

    def save(self, directory: str | Path, force: bool = False) -> list[Path]:
        """The files of ``agentcomm bench --out DIRECTORY`` (``agentcomm report`` reads them)."""
        from agentcomm.bench.results import write_results
        from agentcomm.paths import check_output_dir
        check_output_dir(directory, "results directory")
        return write_results(self.raw, Path(directory), force=force)

    def plot(self) -> Any:
        """A matplotlib Figure: mean ± 95 % CI per method and condition (one panel per task)
        for fixed conditions; the robustness curves (mean per severity) for a sweep."""
        import matplotlib.pyplot as plt

        from agentcomm.report.data import (
            PERF_LABELS,
            dim_label,
            dim_scale,
            method_label,
            task_label,
        )
        from agentcomm.report.figures import style

        s = self.raw.summary
        tasks = list(dict.fromkeys(r.task for r in s))
        if self.settings.sweep:
            dims = list(self.settings.sweep)
            fig, axes = plt.subplots(len(tasks), len(dims), squeeze=False,
                                     figsize=(3.2 * len(dims), 2.8 * len(tasks)))
            for i, t in enumerate(tasks):
                for j, d in enumerate(dims):
                    ax = axes[i][j]
                    for k, m in enumerate(self.settings.methods):
                        rows = sorted((r for r in s if (r.task, r.method, r.impairment)
                                       == (t, m, d)), key=lambda r: r.level)
                        ax.plot([r.severity * dim_scale(d) for r in rows],
                                [r.mean for r in rows], label=method_label(m), **style(m, k))
                    ax.set_title(task_label(t), fontsize=9)
                    ax.set_xlabel(dim_label(d), fontsize=8)
                    ax.set_ylabel(PERF_LABELS.get(t, "performance (%)"), fontsize=8)
                    ax.set_ylim(0, 100)
            axes[0][0].legend(fontsize=7)
            fig.tight_layout()
            return fig
        conds = list(dict.fromkeys(r.condition for r in s))
        methods = list(self.settings.methods)
        fig, axes = plt.subplots(1, len(tasks), squeeze=False, figsize=(4.5 * len(tasks), 3.2))
        width = 0.8 / max(len(methods), 1)
        for i, t in enumerate(tasks):
            ax = axes[0][i]
            for k, m in enumerate(methods):
                rows = {r.condition: r for r in s if (r.task, r.method) == (t, m)}
                xs = [c + (k - (len(methods) - 1) / 2) * width for c in range(len(conds))]
                means = [rows[c].mean if c in rows else math.nan for c in conds]
                cis = [0.0 if c not in rows or math.isnan(rows[c].ci95) else rows[c].ci95
                       for c in conds]
                ax.bar(xs, means, width, yerr=cis, capsize=3, label=method_label(m),
                       color=style(m, k)["color"])
            ax.set_xticks(range(len(conds)), conds, fontsize=8)
            ax.set_ylim(0, 100)
            n = self.settings.episodes
            ax.set_title(f"{task_label(t)}: mean ± 95 % CI of {n} episodes", fontsize=10)
            ax.set_ylabel(PERF_LABELS.get(t, "performance (%)"))
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        return fig

    def figures(self, directory: str | Path) -> dict[str, list[Path]]:
        """Write the figures of this result set (PNG and SVG) to ``directory``: the report's
        sweep figures (robustness curves, NPD heatmap, ranks, radar) for a sweep, and the
        :meth:`plot` of it in either case.  Returns the files by figure name."""
        from agentcomm.paths import check_output_dir
        from agentcomm.report.data import ReportData
        from agentcomm.report.figures import save

        directory = check_output_dir(directory, "figures directory")
        out = {"summary": save(self.plot(), directory, "summary")}
        if self.settings.sweep:
            from agentcomm.report.build import standard_figures
            for name, fig in standard_figures(ReportData(self.raw), directory).items():
                if fig.paths:
                    out[name] = list(fig.paths)
        return out

    def as_dict(self) -> dict[str, Any]:
        """Settings, episodes and summary as plain data (the ``--json`` document)."""
        from agentcomm.bench.results import json_document
        return json_document(self.raw)


def bench(settings_: BenchSettings | None = None, /, **options: Any) -> Results:
    """Run the benchmark in process, like ``agentcomm bench``: give a :class:`BenchSettings`,
    or the options of :func:`settings` (``task``, ``method``, ``sweep``, ``episodes``,
    ``seed``, ``agents``, ``param``, ``policy`` and the impairments ``latency_ms``, ``loss``,
    ``burst``, ``bandwidth``, ``budget``, ``async_steps``, ``stale_steps``, ``conflict``,
    ``step_ms``, ``contention``; ``grid`` / ``sample`` for a joint design)."""
    if settings_ is not None and options:
        raise TypeError("give either a BenchSettings or options, not both")
    return Results(run_bench(settings_ if settings_ is not None else settings(**options)))


def load(directory: str | Path) -> Results:
    """A ``bench --out`` directory (or :meth:`Results.save`) back as :class:`Results`."""
    from agentcomm.bench.results import load_results
    return Results(load_results(Path(directory)))

