"""Figures of a report, written as PNG and SVG (matplotlib, Agg backend, no display needed).

Every builder returns a :class:`Figure` naming the files it wrote, a caption, and what the figure
lacks (``missing``) when the results directory only holds part of the sweep; a builder with
nothing to draw writes no file and says why.  Each builder ``x(data, directory, ...)`` saves what
``draw_x(data, ...)`` returns (the matplotlib figure, still open), so tests inspect the Axes.

Rules every figure follows (what a reviewer checks):

* bands are 95 % confidence intervals of the mean (Student t, as in the tables), drawn as error
  bars in the curve's colour; error bars never blend into a shade no legend entry names;
* curves that coincide exactly (same means and CIs at every level) are drawn once, with one
  combined legend entry ("Full = Compressed = Event"); separate curves are shifted slightly
  apart in x so their error bars stay visible;
* colours come from one colour-blind-safe palette (Okabe-Ito);
* x ticks sit at the levels that were run; a panel whose y-axis is zoomed (it does not start at
  0) has a break mark at the bottom of its y-axis, and a panel where nothing moves says so;
* diverging colour scales are centred at 0, symmetric, with ticks at both ends; numbers carry
  the precision their CI supports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402

from agentcomm.report.data import (  # noqa: E402
    PERF_LABELS,
    ReportData,
    dim_label,
    dim_scale,
    method_label,
    short_label,
    task_label,
)
from agentcomm.report.tables import RANK_RULE, num  # noqa: E402
from agentcomm.settings import DIMENSIONS  # noqa: E402

#: Okabe & Ito (2008), "Color Universal Design": distinguishable under every common colour
#: vision deficiency. The only categorical palette of the report.
OKABE_ITO = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00",
             "#CC79A7")
#: Method styles: a palette colour, a dash pattern and a marker each (grey-scale print too).
STYLES = {
    "no-comm": dict(color="#000000", linestyle=":", marker="x", markersize=6),
    "full": dict(color="#0072B2", linestyle="-", marker="o", markersize=6),
    "compressed": dict(color="#E69F00", linestyle="--", marker="s", markersize=5),
    "event": dict(color="#009E73", linestyle="-.", marker="^", markersize=5),
    "resilient": dict(color="#D55E00", linestyle="-", marker="D", markersize=4.5),
}
_EXTRA = ("#CC79A7", "#56B4E9", "#F0E442")
_MARKERS = "osD^vPX*"
#: Task colours of the radar (same palette, not the method colours' order).
TASK_COLOURS = {"cp": "#0072B2", "nav": "#D55E00", "search": "#009E73"}
DPI = 110
BAND = "error bars: 95 % CI of the mean (Student t)"


def style(method: str, i: int = 0) -> dict:
    if method in STYLES:
        return dict(STYLES[method])
    return dict(color=_EXTRA[i % len(_EXTRA)], linestyle="-", marker="v", markersize=5)


def palette_style(i: int) -> dict:
    """The i-th line of a figure that is not one line per method (e.g. lambda values)."""
    order = ("#E69F00", "#56B4E9", "#009E73", "#CC79A7", "#D55E00", "#000000", "#0072B2",
             "#F0E442")
    dashes = ("-", "--", "-.", ":")
    return dict(color=order[i % len(order)], linestyle=dashes[i % len(dashes)],
                marker=_MARKERS[i % len(_MARKERS)], markersize=5)


@dataclass
class Figure:
    name: str
    caption: str
    paths: list[Path] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    @property
    def png(self) -> Path | None:
        return next((p for p in self.paths if p.suffix == ".png"), None)


def save(fig, directory: Path, name: str) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = directory / f"{name}.{ext}"
        fig.savefig(p, dpi=DPI, bbox_inches="tight",
                    metadata={"Date": None} if ext == "svg" else None)
        paths.append(p)
    plt.close(fig)
    return paths


def _saved(drawn: tuple[Figure, object], directory: Path) -> Figure:
    info, fig = drawn
    if fig is not None:
        info.paths = save(fig, directory, info.name)
    return info


def _n_text(ns: Sequence[int]) -> str:
    ns = sorted({int(n) for n in ns})
    if not ns:
        return "n = ?"
    return f"n = {ns[0]}" if len(ns) == 1 else f"n = {ns[0]}-{ns[-1]}"


def _n_words(ns: Sequence[int]) -> str:
    ns = sorted({int(n) for n in ns})
    if not ns:
        return "an unknown number of"
    return f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"


# ------------------------------------------------------------------ curves (shared)

@dataclass(frozen=True)
class Series:
    """One curve: x in axis units, mean and 95 % CI half-width per point, its style."""

    label: str
    x: np.ndarray
    mean: np.ndarray
    half: np.ndarray
    style: dict


def coinciding(series: Sequence[Series]) -> list[list[Series]]:
    """Series grouped by identical curves (same x, means and CIs: methods that behave the same
    under an impairment, not merely close ones), in first-appearance order."""
    groups: list[list[Series]] = []
    for s in series:
        for g in groups:
            r = g[0]
            if (r.x.shape == s.x.shape and np.allclose(r.x, s.x, rtol=0, atol=1e-12)
                    and np.allclose(r.mean, s.mean, rtol=0, atol=1e-9)
                    and np.allclose(r.half, s.half, rtol=0, atol=1e-9)):
                g.append(s)
                break
        else:
            groups.append([s])
    return groups


def combined_label(labels: Sequence[str]) -> str:
    """One legend entry for coinciding curves: "Full = Compressed = Event"; labels that are
    themselves "name = value" merge into a set, "λ ∈ {1, 2}", before joining."""
    parts: list[str] = []
    sets: dict[str, list[str]] = {}
    for lab in labels:
        name, eq, value = lab.partition(" = ")
        if eq:
            if name not in sets:
                sets[name] = []
                parts.append(name)
            sets[name].append(value)
        else:
            parts.append(lab)
    out = []
    for p in parts:
        if p in sets:
            vals = sets[p]
            out.append(f"{p} = {vals[0]}" if len(vals) == 1 else f"{p} ∈ {{{', '.join(vals)}}}")
        else:
            out.append(p)
    return " = ".join(out)


def draw_series(ax, series: Sequence[Series], dodge: float = 0.008) -> list[list[Series]]:
    """Each group of coinciding series once, with its 95 % CI error bars and a combined label;
    groups shifted apart by ``dodge`` of the x-range so that error bars do not overlap."""
    groups = coinciding(series)
    xs = np.unique(np.concatenate([s.x for s in series])) if series else np.zeros(1)
    width = float(xs.max() - xs.min()) or 1.0
    gap = float(np.diff(xs).min()) if xs.size > 1 else width
    # at most 15 % of a level step in all, so that every point stays at its tick
    step = min(dodge * width, 0.15 * gap / max(1, len(groups) - 1))
    for gi, g in enumerate(groups):
        s = g[0]
        off = (gi - (len(groups) - 1) / 2) * step
        ax.errorbar(s.x + off, s.mean, yerr=s.half, label=combined_label([x.label for x in g]),
                    capsize=2.5, elinewidth=1.0, capthick=1.0, linewidth=1.5, **s.style)
    return groups


def flat(series: Sequence[Series]) -> bool:
    """No point of any curve differs from its first (clean) point beyond the 95 % CIs (the two
    intervals overlap): the panel shows no effect of the impairment."""
    return all(bool(np.all(np.abs(s.mean - s.mean[0]) <= s.half + s.half[0] + 1e-9))
               for s in series)


def y_window(ax, series: Sequence[Series], lo_lim: float = 0.0, hi_lim: float = 100.0,
             min_span: float = 10.0) -> bool:
    """The full [lo_lim, hi_lim] range when the curves use at least half of it; otherwise a
    window of at least ``min_span`` points around them (so that noise of a point or two stays
    small) with a break mark at the bottom of the y-axis.  Returns whether it zoomed."""
    lows = min(float(np.min(s.mean - s.half)) for s in series)
    highs = max(float(np.max(s.mean + s.half)) for s in series)
    full = hi_lim - lo_lim
    if highs - lows >= 0.5 * full:
        ax.set_ylim(lo_lim - 0.02 * full, hi_lim + 0.02 * full)
        return False
    want = max(min_span, 1.25 * (highs - lows))
    mid = 0.5 * (lows + highs)
    lo = max(lo_lim, mid - want / 2)
    hi = lo + want
    if hi > hi_lim + 0.02 * full:
        hi = hi_lim + 0.02 * full
        lo = hi - want
    step = 2.0 if want <= 12 else 5.0
    lo = math.floor(lo / step) * step
    if lo <= lo_lim:
        ax.set_ylim(lo_lim - 0.02 * full, hi)
        return False
    ax.set_ylim(lo, hi)
    _break_mark(ax)
    return True


def _break_mark(ax) -> None:
    """The "//" of a broken axis at the bottom of the left spine: the y-axis does not start at
    0."""
    kw = dict(transform=ax.transAxes, color="black", clip_on=False, linewidth=1.0)
    for dy in (0.0, 0.025):
        ax.plot([-0.018, 0.018], [0.02 + dy - 0.012, 0.02 + dy + 0.012], **kw)


def level_ticks(ax, x: np.ndarray, fontsize: float = 8.0) -> None:
    """Ticks at the levels that were run (labels thinned to every other one when crowded,
    ticks kept)."""
    x = np.asarray(sorted(set(np.round(x, 9))), float)
    ax.set_xticks(x)
    labels = [f"{v:g}" for v in x]
    if len(x) > 11 or max(len(t) for t in labels) * len(x) > 40:
        labels = [t if k % 2 == 0 else "" for k, t in enumerate(labels)]
    ax.set_xticklabels(labels, fontsize=fontsize)
    pad = 0.03 * (float(x.max() - x.min()) or 1.0)
    ax.set_xlim(float(x.min()) - pad, float(x.max()) + pad)


def panel_legend(ax) -> None:
    """The panel's legend under its x-axis label, where it hides no data (entries differ
    between panels because coinciding curves share one)."""
    n = len(ax.get_legend_handles_labels()[1])
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=min(2, n),
              frameon=False, handlelength=2.6, columnspacing=1.2)


def _note(ax, text: str, loc: str = "lower left") -> None:
    x, ha = (0.02, "left") if "left" in loc else (0.98, "right")
    y, va = (0.04, "bottom") if "lower" in loc else (0.96, "top")
    ax.text(x, y, text, transform=ax.transAxes, ha=ha, va=va, fontsize=8, style="italic",
            color="#333333", bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.5))


# ------------------------------------------------------------------ robustness curves

def method_series(data: ReportData, task: str, dim: str) -> list[Series]:
    out = []
    for i, m in enumerate(data.methods):
        c = data.curve(task, m, dim)
        if c is not None:
            out.append(Series(short_label(m), c.severity * dim_scale(dim), c.mean, c.ci95,
                              style(m, i)))
    return out


def draw_robustness(data: ReportData, task: str) -> tuple[Figure, object]:
    """One panel per swept dimension of ``task``; one curve per method (coinciding methods
    once), 95 % CI error bars, a legend per panel."""
    dims = [d for d in data.dims if any(data.curve(task, m, d) for m in data.methods)]
    ns = [n for d in dims for m in data.methods if (c := data.curve(task, m, d)) is not None
          for n in c.n]
    info = Figure(f"robustness_{task}", (
        f"{task_label(task)}: mean {PERF_LABELS.get(task, 'performance (%)')} against "
        f"severity in each dimension's unit, one curve per method; {BAND}, {_n_text(ns)} "
        "episodes per point (the same seeds for every method). Methods whose curves coincide "
        "exactly are drawn once and share a legend entry (\"Full = Compressed = Event\"); "
        "separate curves are shifted apart by at most 15 % of a level step so that their "
        "error bars stay visible. A "
        "panel whose y-axis does not start at 0 is zoomed (break mark at the bottom of its "
        "axis); \"no change beyond the 95 % CIs\" marks a panel where no point's CI misses "
        "its method's clean CI."))
    not_swept = [d for d in DIMENSIONS if d not in dims]
    if not_swept:
        info.missing.append(f"no sweep of {', '.join(not_swept)} for {task_label(task)} "
                            f"(`agentcomm bench --task {task} --sweep "
                            f"{' --sweep '.join(not_swept)}`)")
    if not dims:
        info.missing.insert(0, "nothing to draw: this directory has no sweep")
        return info, None
    ncol = min(3, len(dims))
    nrow = math.ceil(len(dims) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.9 * ncol, 4.3 * nrow), squeeze=False,
                             layout="constrained")
    for ax, d in zip(axes.ravel(), dims, strict=False):
        series = method_series(data, task, d)
        draw_series(ax, series)
        y_window(ax, series)
        if flat(series):
            _note(ax, "no change beyond the 95 % CIs", "lower right")
        ax.set_title(f"{task_label(task)}: {dim_label(d, unit=False)}", fontsize=11)
        ax.set_xlabel(dim_label(d))
        ax.set_ylabel(PERF_LABELS.get(task, "performance (%)"))
        level_ticks(ax, np.concatenate([s.x for s in series]))
        ax.grid(alpha=0.3)
        panel_legend(ax)
    for ax in axes.ravel()[len(dims):]:
        ax.set_visible(False)
    return info, fig


def robustness_curves(data: ReportData, directory: Path, task: str) -> Figure:
    return _saved(draw_robustness(data, task), directory)


# ------------------------------------------------------------------ NPD heatmap

def diverging(ax_or_fig, im, ax, limit: float, label: str):
    """A colour bar for a symmetric scale [-limit, limit] with ticks at both ends and 0."""
    cb = ax_or_fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02)
    cb.set_ticks([-limit, -limit / 2, 0.0, limit / 2, limit])
    cb.set_ticklabels([f"{v:g}" for v in (-limit, -limit / 2, 0.0, limit / 2, limit)])
    cb.set_label(label)
    return cb


def nice_limit(values: np.ndarray) -> float:
    """The symmetric colour limit: max |value| rounded up to a multiple of 10 (at least 10)."""
    v = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 0.0
    return max(10.0, math.ceil(v / 10.0) * 10.0)


def draw_npd_heatmap(data: ReportData) -> tuple[Figure, object]:
    """NPD at maximum severity: methods (rows) x task-dimension (columns), values in cells."""
    ns = [data.clean(t, m).n for t in data.tasks for m in data.methods if data.clean(t, m)]
    info = Figure("npd_heatmap", (
        "NPD (%) at maximum severity, per method and task-dimension: (P(0) - P(max)) / P(0) "
        "x 100 of the mean performance, red = larger drop, blue = better than clean, white = "
        f"0; a symmetric scale centred at 0. {_n_text(ns)} episodes per condition; each cell "
        "is printed with the precision its 95 % CI supports (paired over seeds, delta "
        "method; the table npd_max holds the unrounded values); a bare 0 is exactly 0 (the "
        "same score on every seed), 0.0 a value that rounds to 0. An empty cell: undefined "
        "(clean performance 0) or not run."))
    cols = [(t, d) for t in data.tasks for d in data.dims]
    if not cols:
        info.missing.append("nothing to draw: this directory has no sweep")
        return info, None
    grid = np.full((len(data.methods), len(cols)), np.nan)
    half = np.full_like(grid, np.nan)
    for i, m in enumerate(data.methods):
        for j, (t, d) in enumerate(cols):
            got = data.npd_ci_at_max(t, m, d)
            if got is not None:
                grid[i, j], half[i, j] = got
    if np.isnan(grid).all():
        info.missing.append("no curve reaches its maximum severity")
        return info, None
    missing = [f"{task_label(t)}/{d}" for j, (t, d) in enumerate(cols)
               if np.isnan(grid[:, j]).all()]
    if missing:
        info.missing.append("empty columns: " + ", ".join(missing))
    limit = nice_limit(grid)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.86 * len(cols) + 2.4),
                                    max(2.4, 0.55 * len(data.methods) + 1.6)))
    im = ax.imshow(grid, cmap="RdBu_r", norm=Normalize(vmin=-limit, vmax=limit),
                   aspect="auto")
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            v = grid[i, j]
            if np.isnan(v):
                continue
            text = "0" if v == 0 and half[i, j] == 0 else num(v, half[i, j])
            ax.text(j, i, text, ha="center", va="center", fontsize=8.5,
                    color="white" if abs(v) > 0.6 * limit else "black")
    ax.set_yticks(range(len(data.methods)), [method_label(m) for m in data.methods])
    ax.set_xticks(range(len(cols)), [f"{task_label(t)}\n{d}" for t, d in cols], fontsize=8.5)
    for k in range(1, len(data.tasks)):
        ax.axvline(k * len(data.dims) - 0.5, color="black", linewidth=1.2)
    diverging(fig, im, ax, limit, "NPD at max severity (%)")
    ax.set_title("Normalized performance drop at maximum severity")
    fig.tight_layout()
    return info, fig


def npd_heatmap(data: ReportData, directory: Path) -> Figure:
    return _saved(draw_npd_heatmap(data), directory)


# ------------------------------------------------------------------ rank plot

def draw_rank_plot(data: ReportData) -> tuple[Figure, object]:
    """Statistical method ranks on the clean channel and at each dimension's maximum
    severity, per task."""
    ns = [data.clean(t, m).n for t in data.tasks for m in data.methods if data.clean(t, m)]
    info = Figure("rank_plot", (
        "Method rank (1 = best) on the clean channel and at the maximum severity of each "
        f"dimension, {_n_text(ns)} episodes per condition. {RANK_RULE} Methods sharing a "
        "rank are drawn slightly apart so that every line stays visible."))
    if len(data.methods) < 2:
        info.missing.append("a rank plot needs at least 2 methods; this directory has "
                            f"{len(data.methods)} (`agentcomm bench ... --method all`)")
        return info, None
    tasks = [t for t in data.tasks if data.ranks_at(t, None) is not None]
    if not tasks or not data.dims:
        info.missing.append("nothing to draw: needs a sweep with every method")
        return info, None
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.9 * len(tasks), 3.9), squeeze=False)
    n_m = len(data.methods)
    offsets = (np.arange(n_m) - (n_m - 1) / 2) * 0.08
    for ax, t in zip(axes[0], tasks, strict=True):
        labels = ["clean"] + [f"{d}\nmax" for d in data.dims]
        cols = [data.ranks_at(t, None)] + [data.ranks_at(t, d, -1) for d in data.dims]
        x = np.arange(len(cols))
        for i, m in enumerate(data.methods):
            y = np.array([c[m] if c else np.nan for c in cols])
            ax.plot(x + offsets[i], y + offsets[i], linewidth=1.5, label=short_label(m),
                    **style(m, i))
        ax.set_xticks(x, labels, fontsize=8.5)
        ax.set_yticks(range(1, n_m + 1))
        ax.set_ylim(n_m + 0.5, 0.5)
        ax.set_ylabel("rank (1 = best)")
        ax.set_title(task_label(t))
        ax.grid(alpha=0.3)
    fig.tight_layout()
    h, lab = axes[0][0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=len(lab),
               frameon=False, fontsize=10)
    return info, fig


def rank_plot(data: ReportData, directory: Path) -> Figure:
    return _saved(draw_rank_plot(data), directory)


# ------------------------------------------------------------------ sensitivity radar

RADAR_TICKS = (0, 25, 50, 75, 100)


def draw_radar(data: ReportData) -> tuple[Figure, object]:
    """One polar panel per method: NPD at maximum severity per dimension, one polygon per
    task; 0 at the centre."""
    ns = [data.clean(t, m).n for t in data.tasks for m in data.methods if data.clean(t, m)]
    vals = {(t, m, d): data.npd_at_max(t, m, d) for t in data.tasks for m in data.methods
            for d in data.dims}
    finite = [v for v in vals.values() if v is not None and not math.isnan(v)]
    lowest = min(finite, default=0.0)
    neg = (f" Negative NPD (better than clean; lowest {lowest:.1f}) is drawn at the centre."
           if lowest < 0 else "")
    info = Figure("radar", (
        "Sensitivity radar: NPD (%) at maximum severity per dimension, one panel per method, "
        "one polygon per task (methods with the same NPDs everywhere share a panel); the "
        "centre is NPD 0 (unaffected), the outer ring 100 (all "
        f"performance lost). Means of {_n_text(ns)} episodes per condition (CIs: table "
        f"npd_max and the NPD heatmap).{neg}"))
    if len(data.dims) < 3:
        info.missing.append(f"a radar needs at least 3 swept dimensions; this directory has "
                            f"{len(data.dims)} ({', '.join(data.dims) or 'none'}; "
                            "`agentcomm bench ... --sweep all`)")
        return info, None
    # Methods with identical NPDs everywhere share one panel, titled "Full = Compressed".
    grid = {m: np.array([[np.nan if (v := vals[(t, m, d)]) is None else v for d in data.dims]
                         for t in data.tasks], float) for m in data.methods}
    panels: list[list[str]] = []
    for m in data.methods:
        same = next((p for p in panels if np.allclose(grid[p[0]], grid[m], rtol=0, atol=1e-9,
                                                      equal_nan=True)), None)
        if same is None:
            panels.append([m])
        else:
            same.append(m)
    n = len(panels)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol, 4.3 * nrow),
                             subplot_kw={"projection": "polar"}, squeeze=False)
    angles = np.linspace(0, 2 * np.pi, len(data.dims), endpoint=False)
    closed = np.append(angles, angles[0])
    for ax, group in zip(axes.ravel(), panels, strict=False):
        m = group[0]
        drawn = 0
        for j, t in enumerate(data.tasks):
            v = np.array([vals[(t, m, d)] for d in data.dims], dtype=float)
            if np.isnan(v).all():
                continue
            v = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 100.0)
            c = TASK_COLOURS.get(t, _EXTRA[j % len(_EXTRA)])
            ax.plot(closed, np.append(v, v[0]), color=c, linewidth=1.8, label=task_label(t),
                    marker="o", markersize=3.5)
            drawn += bool(np.any(v > 0))
        ax.set_ylim(0, 100)
        ax.set_theta_offset(np.pi / 2)  # first dimension at the top
        ax.set_theta_direction(-1)
        ax.set_rlabel_position(180.0 / len(data.dims))  # between the first two spokes
        ax.set_yticks(RADAR_TICKS)
        ax.set_yticklabels([str(t) for t in RADAR_TICKS], fontsize=8.5, color="#444444")
        ax.set_xticks(angles, data.dims, fontsize=10.5)
        ax.tick_params(axis="x", pad=6)
        ax.set_title(method_label(m) if len(group) == 1 else
                     " = ".join(short_label(x) for x in group), fontsize=12, pad=16)
        if not drawn:
            ax.text(0.5, 0.5, "NPD 0 in every dimension\nand task (unaffected)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=10,
                    bbox=dict(facecolor="white", edgecolor="#999999", pad=4))
    spare = axes.ravel()[n:]
    for ax in spare:
        ax.set_visible(False)
    handles = [plt.Line2D([], [], color=TASK_COLOURS.get(t, _EXTRA[j % len(_EXTRA)]),
                          linewidth=2.5) for j, t in enumerate(data.tasks)]
    labels = [task_label(t) for t in data.tasks]
    fig.tight_layout(h_pad=2.5)
    if len(spare):
        box = spare[0].get_position()   # the legend fills the first empty slot
        fig.legend(handles, labels, loc="center", bbox_to_anchor=(
            box.x0 + box.width / 2, box.y0 + box.height / 2), frameon=False, fontsize=12,
            title="task", title_fontsize=12)
    else:
        fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.04),
                   ncol=len(labels), frameon=False, fontsize=12)
    return info, fig


def sensitivity_radar(data: ReportData, directory: Path) -> Figure:
    return _saved(draw_radar(data), directory)


# ------------------------------------------------------------------ generic heatmap / lines

def constant_panels(panels: dict[str, np.ndarray]) -> dict[str, float]:
    """Panels whose every finite cell holds the same value (label -> that value)."""
    out = {}
    for label, grid in panels.items():
        v = grid[np.isfinite(grid)]
        if v.size and np.allclose(v, v[0], rtol=0, atol=1e-9):
            out[label] = float(v[0])
    return out


def _layout(n: int, most: int) -> tuple[int, int]:
    """(rows, cols) for n panels with at most ``most`` columns, without an empty slot when
    some column count allows it."""
    if n <= most:
        return 1, n
    for c in range(most, 1, -1):
        if n % c == 0:
            return n // c, c
    return math.ceil(n / most), most


def draw_value_heatmaps(panels: dict[str, np.ndarray], x_labels: Sequence[str],
                        y_labels: Sequence[str], x_title: str, y_title: str, title: str,
                        value_label: str, name: str, caption: str, vmin: float = 0.0,
                        vmax: float = 100.0, cmap: str = "viridis", origin: str = "lower",
                        ncol: int = 3, digits: int = 0, drop_constant: bool = False,
                        merge_identical: bool = False) -> tuple[Figure, object]:
    """One annotated heatmap per panel (e.g. per method), one shared colour scale.

    ``drop_constant``: panels with one value in every cell are not drawn; the title says
    which and their value.  ``merge_identical``: identical panels are drawn once, titled
    "A = B".  Cells are printed with ``digits`` decimals."""
    info = Figure(name, caption)
    const = constant_panels(panels) if drop_constant else {}
    shown: dict[str, np.ndarray] = {}
    for k, v in panels.items():
        if k in const:
            continue
        same = next((s for s, g in shown.items() if merge_identical and g.shape == v.shape
                     and np.allclose(g, v, rtol=0, atol=1e-9, equal_nan=True)), None)
        if same is None:
            shown[k] = v
        else:   # identical panels drawn once, titled with every name
            shown[f"{same} = {k}"] = shown.pop(same)
    if const:
        title += "\n" + "; ".join(f"{k}: {v:.{digits}f} in every cell (not drawn)"
                                  for k, v in const.items())
    n = len(shown)
    if not n:
        info.missing.append("nothing to draw")
        return info, None
    nrow, ncol = _layout(n, ncol)
    cell = 0.42
    w = max(3.2, cell * len(x_labels) + 1.4)
    h = max(2.6, cell * len(y_labels) + 1.2)
    fig, axes = plt.subplots(nrow, ncol, figsize=(w * ncol + 1.0, h * nrow), squeeze=False)
    im = None
    for ax, (label, grid) in zip(axes.ravel(), shown.items(), strict=False):
        im = ax.imshow(grid, cmap=cmap, vmin=vmin, vmax=vmax, origin=origin, aspect="auto")
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                v = grid[i, j]
                if np.isnan(v):
                    continue
                text = f"{v:.{digits}f}"
                ax.text(j, i, "0" if text.strip("-0.") == "" else text, ha="center",
                        va="center", fontsize=7,
                        color="white" if v < vmin + 0.55 * (vmax - vmin) else "black")
        ax.set_xticks(range(len(x_labels)), x_labels, fontsize=7.5)
        ax.set_yticks(range(len(y_labels)), y_labels, fontsize=7.5)
        ax.set_xlabel(x_title)
        ax.set_ylabel(y_title)
        ax.set_title(label, fontsize=10)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.tight_layout()
    cb = fig.colorbar(im, ax=axes.ravel().tolist(), fraction=0.025, pad=0.02)
    cb.set_ticks(np.linspace(vmin, vmax, 5))
    cb.set_label(value_label)
    return info, fig


def value_heatmaps(panels: dict[str, np.ndarray], x_labels: Sequence[str],
                   y_labels: Sequence[str], x_title: str, y_title: str, title: str,
                   value_label: str, directory: Path, name: str, caption: str,
                   **kw) -> Figure:
    """:func:`draw_value_heatmaps`, saved."""
    return _saved(draw_value_heatmaps(panels, x_labels, y_labels, x_title, y_title, title,
                                      value_label, name, caption, **kw), directory)


def draw_line_panels(panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]],
                     x_title: str, y_title: str, name: str, caption: str,
                     styles: dict[str, dict] | None = None, min_span: float = 10.0
                     ) -> tuple[Figure, object]:
    """Panels of curves with 95 % CI error bars: ``panels[panel][line] = (x, mean, ci95)``;
    coinciding lines drawn once with a combined legend entry, ticks at the x values."""
    info = Figure(name, caption)
    if not panels:
        info.missing.append("nothing to draw")
        return info, None
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 4.6), squeeze=False,
                             layout="constrained")
    names = list(dict.fromkeys(k for series in panels.values() for k in series))
    for ax, (title, series) in zip(axes[0], panels.items(), strict=True):
        ss = [Series(label, np.asarray(x, float), np.asarray(y, float),
                     np.zeros(len(y)) if band is None else np.asarray(band, float),
                     dict((styles or {}).get(label) or palette_style(names.index(label))))
              for label, (x, y, band) in series.items()]
        groups = draw_series(ax, ss)
        y_window(ax, ss, min_span=min_span)
        if len(groups) == 1 and len(ss) > 1:
            _note(ax, "all lines coincide", "lower right")
        elif flat(ss):
            _note(ax, "no change beyond the 95 % CIs", "lower right")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(x_title)
        ax.set_ylabel(y_title)
        ax.grid(alpha=0.3)
        level_ticks(ax, np.concatenate([s.x for s in ss]))
        panel_legend(ax)
    return info, fig


def line_panels(panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]],
                x_title: str, y_title: str, directory: Path, name: str, caption: str,
                **kw) -> Figure:
    """:func:`draw_line_panels`, saved."""
    return _saved(draw_line_panels(panels, x_title, y_title, name, caption, **kw), directory)

