"""The reporting standard R1-R5 (SPEC.md §6) as one Markdown block a paper can paste.

R1 clean performance; R2 NPD under loss 20 % and 50 %, latency 100 and 300 ms and one
task-specific condition (:data:`TASK_SPECIFIC`); R3 one robustness curve; R4 rank stability
across >= 3 methods; R5 communication load in bits per step.  Computed for whatever tasks and
methods the results hold; a required condition that is missing raises :class:`MissingConditions`
naming the ``agentcomm bench`` commands that produce it.

The 11-level loss sweep steps by 8 % (0, 8, 16, 24, ... 80 %), so loss 20 % and 50 % are not on
it: they come from fixed-condition runs (``agentcomm bench --loss 0.2``), passed to the report
with ``--with`` or run for it by ``--run-missing``.  A value is never interpolated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agentcomm.report.data import ReportData, dim_label, dim_scale, method_label, task_label
from agentcomm.report.tables import RANK_RULE, Table, pm
from agentcomm.settings import DIMENSIONS

#: R2's common conditions: (dimension, severity in the stored unit).
R2_COMMON = (("loss", 0.2), ("loss", 0.5), ("latency", 100.0), ("latency", 300.0))
#: R2's task-specific condition: the impairment each task's information is most exposed to —
#: CP fuses evidence (conflicting evidence 20 %), NAV follows one directive (stale memory
#: 8 steps), SEARCH's directives are large one-hot vectors (bandwidth collapse 50 %).
TASK_SPECIFIC = {"cp": ("conflict", 0.2), "nav": ("stale", 8), "search": ("bandwidth", 0.5)}
#: R3's preferred curve, in order; the first present one is shown.
R3_PREFERENCE = (("nav", "loss"), ("cp", "conflict"), ("search", "loss"))

FLAG = {"latency": "--latency-ms", "loss": "--loss", "bandwidth": "--bandwidth",
        "async": "--async-steps", "stale": "--stale-steps", "conflict": "--conflict"}


class MissingConditions(Exception):
    """Conditions R1-R5 need that the results do not hold; ``commands`` produce them."""

    def __init__(self, missing: list[str], commands: list[str]) -> None:
        self.missing = missing
        self.commands = commands
        super().__init__("; ".join(missing))


@dataclass(frozen=True)
class Need:
    """One fixed condition to run: tasks, dimension, severity."""

    tasks: tuple[str, ...]
    dim: str
    severity: float

    def command(self, methods: list[str], episodes: int, out: str) -> str:
        tasks = " ".join(f"--task {t}" for t in self.tasks)
        meth = " ".join(f"--method {m}" for m in methods)
        return (f"agentcomm bench {tasks} {meth} {FLAG[self.dim]} {_num(self.severity)} "
                f"--episodes {episodes} --out {out}")

    @property
    def slug(self) -> str:
        return f"{self.dim}-{_num(self.severity)}"


def _num(v: float) -> str:
    return f"{v:g}"


def value(data: ReportData, task: str, method: str, dim: str, severity: float):
    """The summary row of (task, method) at ``dim`` = ``severity``, from a sweep level or a
    fixed condition with only that impairment (named by its settings field, e.g.
    ``latency_ms``); None when absent."""
    names = {dim, DIMENSIONS[dim].field}
    for r in data.summary:
        if (r.task == task and r.method == method and r.impairment in names
                and not (isinstance(r.severity, float) and math.isnan(r.severity))
                and math.isclose(r.severity, severity, rel_tol=1e-9, abs_tol=1e-9)):
            return r
    return None


def needs(data: ReportData) -> list[Need]:
    """Fixed conditions R2 needs that ``data`` lacks (grouped by condition over tasks)."""
    out: dict[tuple, list[str]] = {}
    for t in data.tasks:
        conds = [*R2_COMMON, TASK_SPECIFIC[t]] if t in TASK_SPECIFIC else list(R2_COMMON)
        for dim, sev in conds:
            if any(value(data, t, m, dim, sev) is None for m in data.methods):
                out.setdefault((dim, sev), []).append(t)
    return [Need(tuple(ts), d, s) for (d, s), ts in out.items()]


def check(data: ReportData, directory: str = "DIR") -> None:
    """Raise :class:`MissingConditions` unless R1-R5 can all be computed."""
    missing, commands = [], []
    methods = data.methods
    episodes = data.results.settings.episodes
    if not all(data.clean(t, m) for t in data.tasks for m in methods):
        missing.append("R1/R5: no clean condition for every task and method")
        commands.append(f"agentcomm bench {_tasks(data)} {_meths(methods)} --out {directory}")
    for n in needs(data):
        missing.append(f"R2: {dim_label(n.dim, unit=False)} {_sevtext(n.dim, n.severity)} "
                       f"for {', '.join(task_label(t) for t in n.tasks)}")
        commands.append(n.command(methods, episodes, f"{directory}/r2-{n.slug}"))
    if not data.dims:
        missing.append("R3: no robustness curve (no sweep in the results)")
        commands.append(f"agentcomm bench {_tasks(data)} {_meths(methods)} --sweep loss "
                        f"--out {directory}-sweep")
    if len(methods) < 3:
        missing.append(f"R4: rank stability needs at least 3 methods; the results hold "
                       f"{len(methods)} ({', '.join(methods)})")
        commands.append(f"agentcomm bench {_tasks(data)} --method all --sweep loss "
                        f"--out {directory}")
    if missing:
        raise MissingConditions(missing, commands)


def _tasks(data: ReportData) -> str:
    return " ".join(f"--task {t}" for t in data.tasks)


def _meths(methods: list[str]) -> str:
    return " ".join(f"--method {m}" for m in methods)


def _sevtext(dim: str, sev: float) -> str:
    scale = dim_scale(dim)
    unit = dim_label(dim).split("(")[-1].rstrip(")")
    return f"{sev * scale:g} {unit}"


def r3_choice(data: ReportData) -> tuple[str, str]:
    for t, d in R3_PREFERENCE:
        if t in data.tasks and d in data.dims:
            return t, d
    return data.tasks[0], data.dims[0]


def tables(data: ReportData) -> list[tuple[str, Table]]:
    """(R-number heading, table) pairs; call :func:`check` first."""
    out = []
    rows = []
    for t in data.tasks:
        for m in data.methods:
            s = data.clean(t, m)
            rows.append([task_label(t), method_label(m), pm(s.mean, s.ci95), s.n])
    out.append(("R1. Clean performance", Table(
        "r1_clean", "R1: clean performance (%, mean ± 95 % CI)",
        ["task", "method", "performance", "episodes"], rows, formats={"episodes": "d"})))

    cols: list[tuple[str, float]] = list(R2_COMMON)
    rows = []
    for t in data.tasks:
        spec = TASK_SPECIFIC.get(t)
        for m in data.methods:
            vals = [value(data, t, m, d, s) for d, s in cols]
            extra = value(data, t, m, *spec) if spec else None
            rows.append([task_label(t), method_label(m), *[v.npd for v in vals],
                         f"{extra.npd:.1f} ({spec[0]} {_sevtext(*spec)})" if extra else ""])
    out.append(("R2. Normalized performance drop", Table(
        "r2_npd", "R2: NPD (%) under the standard conditions",
        ["task", "method", *[f"{d} {_sevtext(d, s)}" for d, s in cols], "task-specific"],
        rows, note="NPD = (P(0) - P(σ)) / P(0) x 100 against the same task and method on the "
                   "clean channel. Task-specific: CP conflicting evidence 20 %, NAV stale memory "
                   "8 steps, SEARCH bandwidth collapse 50 %.")))

    t, d = r3_choice(data)
    curves = {m: data.curve(t, m, d) for m in data.methods}
    sev = next(c for c in curves.values() if c is not None).severity
    rows = []
    for k, s in enumerate(sev):
        rows.append([f"{s * dim_scale(d):g}", *[pm(c.mean[k], c.ci95[k]) if c is not None
                                                  and k < len(c.mean) else ""
                                                  for c in curves.values()]])
    out.append((f"R3. Robustness curve ({task_label(t)}, {dim_label(d, unit=False)})", Table(
        "r3_curve", f"R3: {task_label(t)} performance (%, mean ± 95 % CI) against "
                    f"{dim_label(d)}", [dim_label(d), *[method_label(m) for m in curves]],
        rows)))

    rows = []
    for t in data.tasks:
        for d in data.dims:
            rs = data.rank_stability(t, d)
            if rs is None:
                continue
            rows.append([task_label(t), d, len(rs.methods), rs.tau_clean_vs_max,
                         rs.rank_changes])
    out.append(("R4. Rank stability", Table(
        "r4_rank", "R4: rank stability, clean vs maximum severity",
        ["task", "dimension", "methods", "Kendall τ", "rank changes"], rows,
        formats={"methods": "d", "Kendall τ": ".2f"},
        note="Kendall tau-b between the clean and maximum-severity method rankings (empty = "
             "undefined because every method ties on one side). " + RANK_RULE)))

    rows = []
    for t in data.tasks:
        for m in data.methods:
            s = data.clean(t, m)
            rows.append([task_label(t), method_label(m), s.payload_bits_per_step,
                         s.wire_bytes_per_step * 8, s.messages_per_step])
    out.append(("R5. Communication load", Table(
        "r5_load", "R5: communication load per step (measured, clean channel)",
        ["task", "method", "payload bits/step", "wire bits/step", "messages/step"], rows,
        formats={"payload bits/step": ",.0f", "wire bits/step": ",.0f"})))
    return out


def markdown(data: ReportData, source: str) -> str:
    """The R1-R5 block (raises :class:`MissingConditions` when it cannot be complete)."""
    check(data, source)
    s = data.results.settings
    parts = [f"## AgentComm-Bench reporting standard (R1-R5)\n\n"
             f"Tasks: {', '.join(task_label(t) for t in data.tasks)}; methods: "
             f"{', '.join(method_label(m) for m in data.methods)}; {s.episodes} episodes per "
             f"condition, seeds {s.seed}..{s.seed + s.episodes - 1}; source `{source}`.\n"]
    for heading, table in tables(data):
        parts.append(f"### {heading}\n\n{table.markdown()}")
    return "\n".join(parts)
