"""Every report figure, rendered and inspected through its matplotlib Axes (not its pixels):
legend entries against the methods, tick positions against the levels that were run, one
95 % CI error bar per curve (their lengths against the CIs of the data), palette, zoom and
break marks, the diverging scale of the NPD heatmap, statistical ranks in the rank plot."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import to_hex  # noqa: E402
from matplotlib.container import ErrorbarContainer  # noqa: E402

from agentcomm.bench.conditions import BenchSettings  # noqa: E402
from agentcomm.bench.sweep import run_bench  # noqa: E402
from agentcomm.report import figures as F  # noqa: E402
from agentcomm.report.data import ReportData, dim_scale, short_label  # noqa: E402
from agentcomm.report.tables import Table, decimals, num  # noqa: E402

METHODS = ("no-comm", "full", "compressed", "resilient")
DIMS = ("latency", "loss", "conflict")
EPISODES = 4


@pytest.fixture(scope="module")
def data() -> ReportData:
    return ReportData(run_bench(BenchSettings(tasks=("cp", "nav"), methods=METHODS, sweep=DIMS,
                                              episodes=EPISODES)))


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None, f"panel {ax.get_title()!r} has no legend"
    return [t.get_text() for t in leg.get_texts()]


def bars(container: ErrorbarContainer) -> np.ndarray:
    """Half-lengths of a container's vertical error bars."""
    coll = next(c for c in container.lines[2] if isinstance(c, LineCollection))
    return np.array([abs(seg[1][1] - seg[0][1]) / 2 for seg in coll.get_segments()])


def test_robustness_panels_legend_ticks_and_bands(data):
    for task in data.tasks:
        info, fig = F.draw_robustness(data, task)
        try:
            assert "95 % CI" in info.caption and f"n = {EPISODES}" in info.caption
            axes = [ax for ax in fig.axes if ax.get_visible()]
            assert len(axes) == len(DIMS)
            for ax, dim in zip(axes, data.dims, strict=True):
                texts = legend_texts(ax)
                members = [m for t in texts for m in t.split(" = ")]
                # every method exactly once, in one entry (alone or with those it equals)
                assert sorted(members) == sorted(short_label(m) for m in METHODS), texts
                conts = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
                assert [c.get_label() for c in conts] == texts   # a band per legend entry
                by_label = {short_label(m): m for m in METHODS}
                for c, text in zip(conts, texts, strict=True):
                    group = [by_label[x] for x in text.split(" = ")]
                    curves = [data.curve(task, m, dim) for m in group]
                    # the band is the 95 % CI of the data, not the std
                    np.testing.assert_allclose(bars(c), curves[0].ci95, atol=1e-9)
                    for other in curves[1:]:    # members of one entry really coincide
                        np.testing.assert_array_equal(other.mean, curves[0].mean)
                    assert to_hex(c.lines[0].get_color()) in {h.lower() for h in F.OKABE_ITO}
                # separate entries are separate curves
                firsts = [data.curve(task, by_label[t.split(" = ")[0]], dim) for t in texts]
                for i in range(len(firsts)):
                    for j in range(i + 1, len(firsts)):
                        assert not (np.array_equal(firsts[i].mean, firsts[j].mean)
                                    and np.array_equal(firsts[i].ci95, firsts[j].ci95))
                levels = data.curve(task, "full", dim).severity * dim_scale(dim)
                np.testing.assert_allclose(ax.get_xticks(), levels)
        finally:
            plt.close(fig)


def test_flat_panel_zooms_with_a_break_and_says_so():
    fig, ax = plt.subplots()
    x = np.arange(5.0)
    s = [F.Series("a", x, np.array([96.0, 96.2, 95.9, 96.1, 96.0]), np.full(5, 0.3), {}),
         F.Series("b", x, np.array([96.1, 96.0, 96.3, 96.0, 96.2]), np.full(5, 0.3), {})]
    assert F.flat(s)
    assert F.y_window(ax, s)
    lo, hi = ax.get_ylim()
    assert lo > 0 and hi - lo >= 10.0            # zoomed, but ±0.3 is not magnified
    marks = [ln for ln in ax.lines if not ln.get_clip_on()]
    assert len(marks) == 2                       # the "//" break mark
    plt.close(fig)
    fig, ax = plt.subplots()
    s2 = [F.Series("a", x, np.array([96.0, 80, 60, 40, 20]), np.full(5, 2.0), {})]
    assert not F.flat(s2)
    assert not F.y_window(ax, s2)
    assert ax.get_ylim()[0] <= 0 and not [ln for ln in ax.lines if not ln.get_clip_on()]
    plt.close(fig)


def test_coinciding_lines_share_one_entry_and_ticks_sit_at_the_data():
    x = np.arange(0, 21, 2.0)
    y = np.linspace(90, 80, x.size)
    panels = {"p": {"λ = 0": (x, y, np.full(x.size, 1.0)),
                    "λ = 1": (x, y.copy(), np.full(x.size, 1.0)),
                    "ref": (x, y - 5, np.full(x.size, 0.5))}}
    _, fig = F.draw_line_panels(panels, "stale", "F1", "t", "caption")
    ax = fig.axes[0]
    assert legend_texts(ax) == ["λ ∈ {0, 1}", "ref"]
    conts = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    assert len(conts) == 2
    np.testing.assert_allclose(bars(conts[1]), 0.5)
    np.testing.assert_allclose(ax.get_xticks(), x)
    plt.close(fig)
    assert F.combined_label(["Full", "Compressed", "Event"]) == "Full = Compressed = Event"


def test_npd_heatmap_scale_is_symmetric_with_end_ticks(data):
    info, fig = F.draw_npd_heatmap(data)
    try:
        ax, cax = fig.axes[0], fig.axes[1]
        im = ax.images[0]
        lo, hi = im.norm.vmin, im.norm.vmax
        assert lo == -hi and hi >= 10
        ticks = list(cax.get_yticks())
        assert ticks[0] == lo and ticks[-1] == hi and 0.0 in ticks
        texts = [t.get_text() for t in ax.texts]
        assert texts and not any(t in ("-0", "-0.0", "-0.00") for t in texts)
        assert "95 % CI" in info.caption and f"{EPISODES} episodes" in info.caption
    finally:
        plt.close(fig)


def test_precision_follows_the_ci():
    assert [decimals(h) for h in (12.0, 2.3, 0.28, 0.035, 0.0004, 0.0)] == [0, 0, 1, 2, 2, 1]
    assert num(-0.24, 0.1) == "-0.2" and num(-0.04, 0.3) == "0.0" and num(85.456, 0.05) \
        == "85.46"
    t = Table("x", "t", ["mean", "±ci95"], [[96.123, 0.13], [57.44, 5.3], [80.0, 0.04]],
              ci_of={"mean": "±ci95", "±ci95": "±ci95"})
    assert t.text_rows() == [["96.1", "0.1"], ["57", "5"], ["80.00", "0.04"]]
    assert t.csv().splitlines()[1] == "96.123,0.13"     # the files keep every digit


def test_rank_plot_draws_the_statistical_ranks(data):
    info, fig = F.draw_rank_plot(data)
    try:
        assert "paired t-tests" in info.caption
        assert [t.get_text() for t in fig.legends[0].get_texts()] == \
            [short_label(m) for m in METHODS]
        for ax, task in zip(fig.axes, data.tasks, strict=True):
            assert list(ax.get_yticks()) == list(range(1, len(METHODS) + 1))
            cols = [data.ranks_at(task, None)] + [data.ranks_at(task, d) for d in data.dims]
            n = len(METHODS)
            for i, (line, m) in enumerate(zip(ax.lines, METHODS, strict=True)):
                off = (i - (n - 1) / 2) * 0.08
                np.testing.assert_allclose(line.get_ydata() - off, [c[m] for c in cols])
    finally:
        plt.close(fig)


def test_radar_has_zero_at_the_centre_and_says_when_a_panel_is_empty(data):
    _, fig = F.draw_radar(data)
    try:
        polar = [ax for ax in fig.axes if ax.name == "polar" and ax.get_visible()]
        titles = [ax.get_title() for ax in polar]
        names = {"No-Comm": "no-comm", "Full-Comm": "full", "Compressed-Comm": "compressed",
                 "ResilientComm": "resilient", **{short_label(m): m for m in METHODS}}
        members = [names[x] for t in titles for x in t.split(" = ")]
        assert sorted(members) == sorted(METHODS)   # every method once, merged if identical
        for t in titles:
            group = [names[x] for x in t.split(" = ")]
            for m in group[1:]:
                for task in data.tasks:
                    for d in data.dims:
                        assert data.npd_at_max(task, m, d) == data.npd_at_max(task, group[0], d)
        for ax in polar:
            assert ax.get_ylim() == (0.0, 100.0)
            assert min(t.get_fontsize() for t in ax.get_xticklabels()) >= 10
        nocomm = polar[0]
        assert nocomm.get_title() == "No-Comm"
        assert any("NPD 0" in t.get_text() for t in nocomm.texts)
        assert len(fig.legends) == 1   # in the spare slot, not above the panels
    finally:
        plt.close(fig)


def test_heatmaps_drop_constant_panels_and_merge_identical_ones():
    g = np.arange(12.0).reshape(3, 4)
    panels = {"No-Comm": np.full((3, 4), 4.0), "Full": g, "Event": g.copy(), "Res": g + 1,
              "Comp": g + 2}
    _, fig = F.draw_value_heatmaps(panels, list("abcd"), list("xyz"), "x", "y", "T", "v",
                                   "n", "c", drop_constant=True, merge_identical=True)
    try:
        shown = [ax for ax in fig.axes if ax.get_visible() and ax.images]
        assert [ax.get_title() for ax in shown] == ["Full = Event", "Res", "Comp"]
        assert not [ax for ax in fig.axes if not ax.get_visible()]    # no empty slot
        assert "No-Comm: 4 in every cell" in fig._suptitle.get_text()
    finally:
        plt.close(fig)
