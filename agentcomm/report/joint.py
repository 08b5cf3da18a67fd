"""Joint designs in a report: how much impairments interact.

For every pair (A, B) of a factorial design, the mean performance ``M[a, b]`` over the 11 x 11
levels, and the **additive prediction** from the two one-dimensional sweeps (the grid's axes)
``M[a, 0] + M[0, b] - M[0, 0]``: what the pair would give if each impairment cost the same
with or without the other.  The **interaction** is observed minus additive: negative where the
two together hurt more than the sum of their parts (they compound), positive where less (one
masks the other, or the floor is reached).  Sampled designs (LHS, Sobol) have no grid: a
least-squares fit of performance on normalised severities with all pairwise products gives
each pair's interaction coefficient instead.
"""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentcomm.bench.designs import ALL_DIMS, levels_of
from agentcomm.bench.sweep import BenchResults
from agentcomm.report.data import dim_label, method_label, task_label
from agentcomm.report.figures import Figure, plt, save
from agentcomm.report.tables import Table
from agentcomm.settings import DIMENSIONS, LEVELS


@dataclass(frozen=True)
class PairGrid:
    """Mean performance over the 11 x 11 levels of dimensions ``a`` (rows) and ``b`` (columns),
    the additive prediction and the interaction; NaN where the design has no episode."""

    task: str
    method: str
    a: str
    b: str
    mean: np.ndarray
    additive: np.ndarray
    n: np.ndarray

    @property
    def interaction(self) -> np.ndarray:
        return self.mean - self.additive

    @property
    def multiplicative(self) -> np.ndarray:
        """``P(a, 0) P(0, b) / P(0, 0)``: the prediction if the two impairments removed
        independent shares of the performance (as independent delivery failures do); unlike
        the additive one it cannot fall below zero, so it separates compounding from the
        floor."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.mean[:, :1] * self.mean[:1, :] / self.mean[0, 0]

    def strongest(self) -> tuple[float, int, int]:
        """(interaction, level of a, level of b) of the cell with the largest |interaction|."""
        inter = self.interaction
        if np.isnan(inter).all():
            return math.nan, -1, -1
        i, j = np.unravel_index(np.nanargmax(np.abs(inter)), inter.shape)
        return float(inter[i, j]), int(i), int(j)


def _levels(results: BenchResults) -> dict[str, dict[str, float]]:
    """Each condition label's level per dimension (from the settings' conditions)."""
    channels = results.extra.get("channels") or {
        c.label: c.channel for c in results.settings.conditions()}
    return {label: {n: lv[1] for n, lv in levels_of(ch).items()}
            for label, ch in channels.items()}


def pair_grids(results: BenchResults) -> list[PairGrid]:
    """A :class:`PairGrid` per (task, method) and pair of a factorial design's blocks."""
    design = results.settings.design
    if design is None or design.sampler is not None:
        return []
    pairs = list(dict.fromkeys(p for block in design.blocks
                               for p in itertools.combinations(block, 2)))
    levels = _levels(results)
    sums: dict[tuple, float] = defaultdict(float)
    counts: dict[tuple, int] = defaultdict(int)
    for r in results.episodes:
        key = (r.task, r.method, tuple(levels[r.condition][n] for n in ALL_DIMS))
        sums[key] += r.performance
        counts[key] += 1
    index = {n: i for i, n in enumerate(ALL_DIMS)}
    out = []
    tasks = list(dict.fromkeys(r.task for r in results.episodes))
    methods = list(dict.fromkeys(r.method for r in results.episodes))
    for task in tasks:
        for method in methods:
            for a, b in pairs:
                mean = np.full((LEVELS, LEVELS), np.nan)
                n = np.zeros((LEVELS, LEVELS), dtype=np.int64)
                for i in range(LEVELS):
                    for j in range(LEVELS):
                        lv = [0.0] * len(ALL_DIMS)
                        lv[index[a]], lv[index[b]] = float(i), float(j)
                        key = (task, method, tuple(lv))
                        if counts.get(key):
                            mean[i, j] = sums[key] / counts[key]
                            n[i, j] = counts[key]
                additive = mean[:, :1] + mean[:1, :] - mean[0, 0]
                out.append(PairGrid(task, method, a, b, mean, additive, n))
    return out


def _ticks(dim: str) -> list[str]:
    d = DIMENSIONS[dim]
    scale = 100.0 if d.unit.startswith("fraction") else 1.0
    return [f"{d.severity(k) * scale:g}" for k in range(LEVELS)]


def pair_figure(grids: list[PairGrid], fig_dir: Path) -> Figure:
    """One pair of one task: per method (rows) the observed mean, the additive prediction and
    the interaction (observed minus additive, diverging colours centred on 0)."""
    g0 = grids[0]
    name = f"joint_{g0.task}_{g0.a}_{g0.b}"
    rows = len(grids)
    fig, axes = plt.subplots(rows, 3, figsize=(11.5, 3.2 * rows + 0.6), squeeze=False)
    lim = max(float(np.nanmax(np.abs(g.interaction))) if not np.isnan(g.interaction).all()
              else 0.0 for g in grids) or 1.0
    for r, g in enumerate(grids):
        panels = ((g.mean, "observed mean", "viridis", 0.0, 100.0),
                  (g.additive, "additive prediction", "viridis", 0.0, 100.0),
                  (g.interaction, "interaction (observed - additive)", "RdBu", -lim, lim))
        for c, (values, title, cmap, lo, hi) in enumerate(panels):
            ax = axes[r][c]
            im = ax.imshow(values, origin="lower", cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
            ax.set_title(f"{method_label(g.method)}: {title}", fontsize=9)
            ax.set_xticks(range(0, LEVELS, 2), _ticks(g.b)[::2], fontsize=7)
            ax.set_yticks(range(0, LEVELS, 2), _ticks(g.a)[::2], fontsize=7)
            ax.set_xlabel(dim_label(g.b), fontsize=8)
            ax.set_ylabel(dim_label(g.a), fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    fig.suptitle(f"{task_label(g0.task)}: {dim_label(g0.a, False)} x {dim_label(g0.b, False)} "
                 "(mean performance, %)", fontsize=11)
    fig.tight_layout()
    paths = save(fig, fig_dir, name)
    missing = [f"{g.method}: {int((g.n == 0).sum())} of {LEVELS * LEVELS} cells have no "
               "episode" for g in grids if (g.n == 0).any()]
    return Figure(name, f"{task_label(g0.task)}, {g0.a} x {g0.b}: observed mean performance, "
                  "the additive prediction from the two 1-D sweeps (the grid's axes) and their "
                  "difference. Blue: the pair hurts less than the sum of its parts; red: more.",
                  paths, missing)


def pair_residuals(grids: list[PairGrid]) -> dict[tuple[str, str, str], float]:
    """(method, a, b) -> mean over the pair's joint cells (both levels >= 1) of observed
    minus the multiplicative prediction."""
    return {(g.method, g.a, g.b): float(np.nanmean((g.mean - g.multiplicative)[1:, 1:]))
            for g in grids}


def interaction_matrix(grids: list[PairGrid], fig_dir: Path) -> Figure:
    """One task, every pair at a glance: per method a dimension x dimension matrix of the mean
    residual against the multiplicative prediction over the pair's 10 x 10 joint cells
    (red: the pair hurts more than independent shares would; blue: less)."""
    task = grids[0].task
    methods = list(dict.fromkeys(g.method for g in grids))
    dims = [d for d in ALL_DIMS if any(d in (g.a, g.b) for g in grids)]
    pos = {d: i for i, d in enumerate(dims)}
    mats = {m: np.full((len(dims), len(dims)), np.nan) for m in methods}
    for (method, a, b), v in pair_residuals(grids).items():
        mats[method][pos[a], pos[b]] = mats[method][pos[b], pos[a]] = v
    lim = max(float(np.nanmax(np.abs(m))) if not np.isnan(m).all() else 0.0
              for m in mats.values()) or 1.0
    fig, axes = plt.subplots(1, len(methods), figsize=(3.6 * len(methods) + 0.8, 3.6),
                             squeeze=False)
    for ax, m in zip(axes[0], methods, strict=True):
        im = ax.imshow(mats[m], cmap="RdBu", vmin=-lim, vmax=lim)
        ax.set_xticks(range(len(dims)), dims, rotation=45, fontsize=7)
        ax.set_yticks(range(len(dims)), dims, fontsize=7)
        for i in range(len(dims)):
            for j in range(len(dims)):
                if not np.isnan(mats[m][i, j]):
                    ax.text(j, i, f"{mats[m][i, j]:.1f}", ha="center", va="center",
                            fontsize=6)
        ax.set_title(method_label(m), fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), fraction=0.02, pad=0.02)
    fig.suptitle(f"{task_label(task)}: mean residual against the multiplicative prediction per "
                 "pair (percentage points)", fontsize=10)
    name = f"joint_{task}_matrix"
    return Figure(name, f"{task_label(task)}: for every pair, the mean over its joint cells of "
                  "observed minus P(a,0) P(0,b) / P(0,0). Red: the pair compounds beyond "
                  "independent shares; blue: it masks.", save(fig, fig_dir, name))


def interaction_table(grids: list[PairGrid], top: int = 3) -> Table:
    """Per task and method, the ``top`` pairs with the strongest interaction (largest |observed
    - additive| of any cell), with where it is and the mean interaction over the grid."""
    by: dict[tuple[str, str], list[PairGrid]] = defaultdict(list)
    for g in grids:
        by[(g.task, g.method)].append(g)
    rows = []
    for (task, method), gs in by.items():
        ranked = sorted(gs, key=lambda g: -abs(np.nan_to_num(g.strongest()[0])))
        for rank, g in enumerate(ranked[:top], 1):
            v, i, j = g.strongest()
            if math.isnan(v):
                continue
            rows.append([task_label(task), method_label(method), rank, f"{g.a} x {g.b}",
                         v, f"{g.a} {_ticks(g.a)[i]}, {g.b} {_ticks(g.b)[j]}",
                         float(np.nanmean(g.interaction)), float(g.mean[i, j]),
                         float(g.additive[i, j]), float(g.mean[i, j] - g.multiplicative[i, j]),
                         float(np.nanmax(np.abs(g.mean - g.multiplicative)))])
    return Table("joint_interactions", "Strongest interactions: observed minus additive "
                 "prediction (percentage points)",
                 ["task", "method", "rank", "pair", "interaction", "at", "mean interaction",
                  "observed", "additive", "obs - mult. there", "max |obs - mult.|"], rows,
                 formats={"rank": "d"},
                 note="Additive prediction: P(a, 0) + P(0, b) - P(0, 0) from the grid's axes "
                      "(the 1-D sweeps). Negative: the pair compounds; positive: it masks "
                      "(often the floor: the additive prediction falls below 0). Multiplicative "
                      "prediction: P(a, 0) P(0, b) / P(0, 0), independent shares of loss.")


def sampled_interactions(results: BenchResults) -> Table | None:
    """A sampled design: per task and method, the least-squares fit of performance on the
    normalised severities x_i in [0, 1] with squares and all pairwise products; the pairwise
    coefficients are the interactions (percentage points at both maxima), ranked by size."""
    design = results.settings.design
    if design is None or design.sampler is None:
        return None
    dims = list(design.dims)
    levels = _levels(results)
    by: dict[tuple[str, str], list[tuple[list[float], float]]] = defaultdict(list)
    for r in results.episodes:
        x = [levels[r.condition][n] / (LEVELS - 1) for n in dims]
        by[(r.task, r.method)].append((x, r.performance))
    pairs = list(itertools.combinations(range(len(dims)), 2))
    rows = []
    for (task, method), pts in by.items():
        x = np.array([p[0] for p in pts])
        y = np.array([p[1] for p in pts])
        cols = [np.ones(len(y))] + [x[:, i] for i in range(len(dims))]
        cols += [x[:, i] ** 2 for i in range(len(dims))]
        cols += [x[:, i] * x[:, j] for i, j in pairs]
        a = np.stack(cols, axis=1)
        if len(y) <= a.shape[1]:
            continue
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        resid = y - a @ coef
        r2 = 1.0 - float(resid @ resid) / max(float(((y - y.mean()) ** 2).sum()), 1e-12)
        inter = coef[1 + 2 * len(dims):]
        for rank, k in enumerate(np.argsort(-np.abs(inter))[:3], 1):
            i, j = pairs[k]
            rows.append([task_label(task), method_label(method), rank,
                         f"{dims[i]} x {dims[j]}", float(inter[k]), r2])
    return Table("sampled_interactions", "Sampled design: strongest pairwise interaction "
                 "coefficients of a quadratic fit (percentage points at both maxima)",
                 ["task", "method", "rank", "pair", "coefficient", "R^2 of fit"], rows,
                 formats={"rank": "d", "R^2 of fit": ".3f"})


def joint_sections(report, results: BenchResults) -> None:
    """Add the joint-design sections to a :class:`~agentcomm.report.build.Report`."""
    from agentcomm.report.build import Section

    grids = pair_grids(results)
    if grids:
        sec = report.add(Section(
            "Joint impairments", "Per pair of dimensions: observed mean, the additive "
            "prediction from the two 1-D sweeps, and the interaction (observed - additive). "
            "See agentcomm/report/joint.py for the definitions."))
        sec.items.append(interaction_table(grids))
        by_task: dict[str, list[PairGrid]] = defaultdict(list)
        for g in grids:
            by_task[g.task].append(g)
        for gs in by_task.values():
            if len({(g.a, g.b) for g in gs}) > 1:
                sec.items.append(interaction_matrix(gs, report.figures_dir))
        by: dict[tuple[str, str, str], list[PairGrid]] = defaultdict(list)
        for g in grids:
            by[(g.task, g.a, g.b)].append(g)
        for gs in by.values():
            sec.items.append(pair_figure(gs, report.figures_dir))
    table = sampled_interactions(results)
    if table is not None:
        report.add(Section("Sampled joint design", f"{results.settings.design.sampler} design of "
                           f"{results.settings.design.samples:,} points over "
                           f"{', '.join(results.settings.design.dims)}.", items=[table]))
