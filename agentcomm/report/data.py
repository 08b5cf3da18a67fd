"""The numbers a report is made of, indexed for tables and figures.

:class:`ReportData` wraps the summary of a :class:`~agentcomm.bench.sweep.BenchResults` (one
``bench --out`` directory or an in-memory run) and answers the questions tables and figures ask:
which tasks, methods and swept dimensions are present, the robustness curve of a (task, method,
dimension), NPD at maximum severity, AURC, rank stability.  Missing pieces give ``None``, never an
exception, so a partial directory (one task, one sweep, fixed conditions only) still reports.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from agentcomm.bench.sweep import BenchResults, SummaryRecord
from agentcomm.metrics import RankStability, aurc, npd_ci, stat_rank_stability, stat_ranks
from agentcomm.settings import DIMENSIONS, LEVELS

TASK_LABELS = {"cp": "CP", "nav": "NAV", "search": "SEARCH"}
METHOD_LABELS = {"no-comm": "No-Comm", "full": "Full-Comm", "compressed": "Compressed-Comm",
                 "event": "Event-Triggered", "resilient": "ResilientComm"}
#: Short names for figure legends, where coinciding methods share one entry ("Full = Event").
SHORT_LABELS = {"no-comm": "No-Comm", "full": "Full", "compressed": "Compressed",
                "event": "Event", "resilient": "Resilient"}
PERF_LABELS = {"cp": "F1 (%)", "nav": "waypoints reached (%)", "search": "targets found (%)"}
UNIT_LABELS = {"latency": ("latency", "ms", 1.0), "loss": ("packet loss", "%", 100.0),
               "bandwidth": ("bandwidth reduction", "%", 100.0),
               "async": ("async extra delay", "steps", 1.0),
               "stale": ("stale memory", "steps", 1.0),
               "conflict": ("conflicting evidence", "% of elements", 100.0)}


def task_label(task: str) -> str:
    return TASK_LABELS.get(task, task)


def method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def short_label(method: str) -> str:
    return SHORT_LABELS.get(method, method)


def dim_label(dim: str, unit: bool = True) -> str:
    name, u, _ = UNIT_LABELS.get(dim, (dim, "", 1.0))
    return f"{name} ({u})" if unit and u else name


def dim_scale(dim: str) -> float:
    """Factor from the stored severity to the axis unit (fractions are shown in %)."""
    return UNIT_LABELS.get(dim, (dim, "", 1.0))[2]


@dataclass(frozen=True)
class Curve:
    """A robustness curve: per severity (stored unit), mean, std and 95 % CI of performance."""

    severity: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    ci95: np.ndarray
    n: np.ndarray

    @property
    def complete(self) -> bool:
        return len(self.severity) == LEVELS


class ReportData:
    """Index over summary rows: ``(task, method, impairment, level) -> SummaryRecord``."""

    def __init__(self, results: BenchResults) -> None:
        self.results = results
        self.summary: list[SummaryRecord] = results.summary
        s = results.settings
        present_tasks = {r.task for r in self.summary}
        present_methods = {r.method for r in self.summary}
        self.tasks = _ordered(s.tasks, [r.task for r in self.summary], present_tasks)
        self.methods = _ordered(s.methods, [r.method for r in self.summary], present_methods)
        swept = {r.impairment for r in self.summary if r.impairment in DIMENSIONS
                 and r.level is not None}
        self.dims = [d for d in DIMENSIONS if d in swept]
        self._by: dict[tuple, SummaryRecord] = {}
        for r in self.summary:
            self._by[(r.task, r.method, r.impairment, r.level)] = r
        # Per-episode scores by seed: the paired tests behind ranks and NPD CIs need them.
        self._samples: dict[tuple, dict[int, float]] = defaultdict(dict)
        for e in results.episodes:
            self._samples[(e.task, e.method, e.impairment, e.level)][e.seed] = e.performance
        self._sent: dict[tuple, list[float]] = defaultdict(list)
        self._pr: dict[tuple, list[tuple]] = defaultdict(list)
        # Clean episodes repeat once per swept dimension: read them from one place.
        has_clean = any(r.impairment == "clean" for r in self.summary)
        clean_imp = "clean" if has_clean else (self.dims[0] if self.dims else None)
        for e in results.episodes:
            if e.level == 0 and e.impairment == clean_imp:
                key = (e.task, e.method)
                self._sent[key].append(e.sent_fraction)
                if e.precision is not None:
                    self._pr[key].append((e.precision, e.recall))

    # ---------------------------------------------------------------- lookups
    def clean(self, task: str, method: str) -> SummaryRecord | None:
        r = self._by.get((task, method, "clean", 0))
        if r is None:
            for d in self.dims:
                r = self._by.get((task, method, d, 0))
                if r is not None:
                    break
        return r

    def samples(self, task: str, method: str, impairment: str, level: int | None
                ) -> dict[int, float]:
        """Seed -> performance of one condition (empty when absent)."""
        return dict(self._samples.get((task, method, impairment, level), {}))

    def clean_samples(self, task: str, method: str) -> dict[int, float]:
        got = self._samples.get((task, method, "clean", 0))
        if not got:
            got = next((self._samples[(task, method, d, 0)] for d in self.dims
                        if self._samples.get((task, method, d, 0))), {})
        return dict(got)

    def level_samples(self, task: str, method: str, dim: str, index: int) -> dict[int, float]:
        """Seed -> performance at level ``index`` of a swept dimension (-1 = its maximum)."""
        levels = [k for k in range(LEVELS) if (task, method, dim, k) in self._by]
        if len(levels) < 2:
            return {}
        level = levels[index]
        got = self.samples(task, method, dim, level)
        return got if got or level else self.clean_samples(task, method)

    def ranks_at(self, task: str, dim: str | None, index: int = -1) -> dict[str, float] | None:
        """Statistical ranks of every method on the clean channel (``dim`` None) or at level
        ``index`` of ``dim``; None when a method lacks that condition."""
        cols = {m: (self.clean_samples(task, m) if dim is None
                    else self.level_samples(task, m, dim, index)) for m in self.methods}
        if len(cols) < 2 or not all(cols.values()):
            return None
        return stat_ranks(cols)

    def npd_ci_at_max(self, task: str, method: str, dim: str) -> tuple[float, float] | None:
        """(NPD, 95 % CI half-width) at the maximum severity, paired over seeds."""
        c = self.curve(task, method, dim)
        if c is None or not c.complete:
            return None
        p0 = self.clean_samples(task, method)
        p = self.level_samples(task, method, dim, -1)
        if not p0 or not p or not set(p0) & set(p):
            return None
        return npd_ci(p0, p)

    def clean_sent_fraction(self, task: str, method: str) -> float | None:
        v = self._sent.get((task, method))
        return float(np.mean(v)) if v else None

    def clean_precision_recall(self, task: str, method: str) -> tuple[float | None, ...]:
        v = self._pr.get((task, method))
        if not v:
            return (None, None)
        a = np.asarray(v, dtype=float)
        return float(a[:, 0].mean()), float(a[:, 1].mean())

    def curve(self, task: str, method: str, dim: str) -> Curve | None:
        rows = [self._by.get((task, method, dim, k)) for k in range(LEVELS)]
        rows = [r for r in rows if r is not None]
        if len(rows) < 2:
            return None
        return Curve(np.array([r.severity for r in rows], float),
                     np.array([r.mean for r in rows], float),
                     np.array([r.std for r in rows], float),
                     np.array([r.ci95 for r in rows], float),
                     np.array([r.n for r in rows], int))

    def mean_at(self, task: str, method: str, dim: str, index: int) -> float | None:
        c = self.curve(task, method, dim)
        return None if c is None else float(c.mean[index])

    def npd_at_max(self, task: str, method: str, dim: str) -> float | None:
        c = self.curve(task, method, dim)
        if c is None or not c.complete:
            return None
        p0, p = float(c.mean[0]), float(c.mean[-1])
        return math.nan if p0 == 0 else (p0 - p) / p0 * 100.0

    def npd_at(self, task: str, method: str, dim: str, severity: float) -> float | None:
        """NPD at one severity of a swept dimension (None when that level was not run)."""
        c = self.curve(task, method, dim)
        if c is None:
            return None
        hit = np.nonzero(np.isclose(c.severity, severity))[0]
        if not hit.size:
            return None
        p0 = float(c.mean[0])
        return math.nan if p0 == 0 else (p0 - float(c.mean[hit[0]])) / p0 * 100.0

    def aurc(self, task: str, method: str, dim: str) -> float | None:
        c = self.curve(task, method, dim)
        if c is None or not c.complete or c.mean[0] == 0:
            return None
        return aurc(c.severity, c.mean)

    def rank_stability(self, task: str, dim: str) -> RankStability | None:
        """Statistical rank stability (:func:`agentcomm.metrics.stat_rank_stability`)."""
        curves = {m: self.curve(task, m, dim) for m in self.methods}
        curves = {m: c for m, c in curves.items() if c is not None and c.complete}
        if len(curves) < 2:
            return None
        sev = next(iter(curves.values())).severity
        samples = {m: [self.level_samples(task, m, dim, k) for k in range(len(sev))]
                   for m in curves}
        if any(not x for v in samples.values() for x in v):
            return None
        return stat_rank_stability(samples, sev)

    @property
    def has_sweep(self) -> bool:
        return bool(self.dims)


def _ordered(preferred, appearance, present) -> list[str]:
    out = [x for x in preferred if x in present]
    for x in appearance:
        if x not in out:
            out.append(x)
    return out
