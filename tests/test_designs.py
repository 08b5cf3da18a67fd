"""Joint designs (issue 14): factorial grids and sampled designs, their result rows, and the
interaction analysis of the report."""

from __future__ import annotations

import csv
import itertools
import json

import numpy as np
import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.designs import (
    DESIGN_FIELDS,
    Design,
    design_columns,
    parse_design,
    unit_points,
)
from agentcomm.bench.results import load_results, write_results
from agentcomm.bench.sweep import run_bench
from agentcomm.report.joint import pair_grids, sampled_interactions
from agentcomm.settings import DIMENSIONS, ChannelSettings, SettingsError


def test_parse_grid_forms():
    assert parse_design(["loss,bandwidth"]).blocks == (("loss", "bandwidth"),)
    assert len(parse_design(["all"]).blocks) == 15
    with pytest.raises(SettingsError, match="--sample lhs:N"):
        parse_design(["all6"])  # the 11^6 factorial: too large for the in-memory planner
    assert parse_design(["loss,bandwidth,latency,async"]).n_conditions() == 11 ** 4
    assert parse_design(["all6"], "lhs:10").dims == tuple(DIMENSIONS)
    assert parse_design([]) is None
    d = parse_design([], "lhs:20")
    assert (d.sampler, d.samples, d.dims) == ("lhs", 20, tuple(DIMENSIONS))
    d = parse_design(["loss,conflict"], "sobol:8")
    assert d.dims == ("loss", "conflict")
    for bad in (["loss"], ["loss,nope"], ["loss,loss"]):
        with pytest.raises(SettingsError):
            parse_design(bad)
    for bad in ("lhs", "lhs:x", "grid:4", "lhs:0"):
        with pytest.raises(SettingsError):
            parse_design([], bad)


def test_design_settings_validation():
    d = parse_design(["loss,bandwidth"])
    with pytest.raises(SettingsError, match="replace --sweep"):
        BenchSettings(design=d, sweep=("loss",))
    with pytest.raises(SettingsError, match="do not also fix"):
        BenchSettings(design=d, channel=ChannelSettings(loss=0.2))
    with pytest.raises(SettingsError, match="budget"):
        BenchSettings(design=d, channel=ChannelSettings(budget=1.0))
    # settings.json of a run without a design is unchanged: no "design" key at all
    assert "design" not in BenchSettings().to_dict()
    s = BenchSettings(design=parse_design(["all"], "lhs:5"))
    assert BenchSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s


def test_grid_conditions_are_clean_axes_and_cells():
    s = BenchSettings(design=parse_design(["loss,bandwidth"]))
    conds = s.conditions()
    assert len(conds) == 1 + 2 * 11 + 10 * 10
    assert len({c.channel for c in conds if c.impairment != "clean" and c.level != 0}) == 120
    cells = [c for c in conds if c.impairment == "loss+bandwidth"]
    assert {(c.channel.loss, c.channel.bandwidth) for c in cells} == {
        (DIMENSIONS["loss"].severity(i), DIMENSIONS["bandwidth"].severity(j))
        for i in range(1, 11) for j in range(1, 11)}
    # every pair: the 6 sweeps are shared, 15 x 100 joint cells
    assert len(BenchSettings(design=parse_design(["all"])).conditions()) == 1 + 66 + 1500


def test_axes_of_a_design_equal_the_1d_sweep():
    """The grid's axes are the 1-D sweeps, episode for episode (same draws, same dedup)."""
    grid = run_bench(BenchSettings(tasks=("nav",), methods=("full", "resilient"),
                                   design=parse_design(["loss,latency"]), episodes=2))
    sweep = run_bench(BenchSettings(tasks=("nav",), methods=("full", "resilient"),
                                    sweep=("latency", "loss"), episodes=2))
    key = lambda r: (r.method, r.impairment, r.level, r.episode)  # noqa: E731
    axes = {key(r): r for r in grid.episodes if r.level is not None and r.impairment != "clean"}
    assert len(axes) == len(sweep.episodes)
    for r in sweep.episodes:
        assert axes[key(r)] == r


def test_result_rows_carry_every_dimension_level(tmp_path):
    s = BenchSettings(tasks=("nav",), methods=("full",), design=parse_design(["loss,async"]),
                      episodes=2)
    res = run_bench(s)
    write_results(res, tmp_path)
    with open(tmp_path / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(res.episodes) == 123 * 2
    assert set(DESIGN_FIELDS) <= set(rows[0])
    cells = {(float(r["loss_level"]), float(r["async_level"])) for r in rows}
    assert cells == {(float(i), float(j)) for i in range(11) for j in range(11)}
    r = next(r for r in rows if r["condition"] == "loss=0.4,async_steps=7")
    assert (r["loss_severity"], r["loss_level"], r["async_severity"], r["async_level"]) == (
        "0.4", "5.0", "7.0", "7.0")
    assert r["latency_level"] == "0.0"
    # the results read back (extra columns are ignored by the standard reader)
    back = load_results(tmp_path)
    assert back.settings == s
    assert [(r.condition, r.seed, r.performance) for r in back.episodes] == [
        (r.condition, r.seed, r.performance) for r in res.episodes]
    assert design_columns(ChannelSettings(conflict=0.4))[-2:] == [0.4, 10.0]


def test_interaction_is_observed_minus_additive_and_zero_on_the_axes(tmp_path):
    s = BenchSettings(tasks=("nav",), methods=("full",), design=parse_design(["loss,bandwidth"]),
                      episodes=3)
    write_results(run_bench(s), tmp_path)
    (g,) = pair_grids(load_results(tmp_path))
    assert (g.a, g.b) == ("loss", "bandwidth")
    # the clean cell holds the clean reference and both axes' level 0 (the same 3 episodes)
    assert g.n[0, 0] == 9 and (g.n.reshape(-1)[1:] == 3).all()
    inter = g.interaction
    assert np.allclose(inter[0, :], 0) and np.allclose(inter[:, 0], 0)
    i, j = 6, 3
    assert inter[i, j] == pytest.approx(g.mean[i, j] - (g.mean[i, 0] + g.mean[0, j]
                                                        - g.mean[0, 0]))
    assert g.multiplicative[i, j] == pytest.approx(g.mean[i, 0] * g.mean[0, j] / g.mean[0, 0])
    v, a, b = g.strongest()
    assert abs(v) == pytest.approx(np.abs(inter).max()) and a > 0 and b > 0


@pytest.mark.parametrize("sampler", ["lhs", "sobol"])
def test_sampled_designs_are_seeded_and_space_filling(sampler):
    n = 64
    pts = unit_points(Design(sampler=sampler, samples=n, dims=tuple(DIMENSIONS), seed=42))
    assert pts.shape == (n, 6) and ((pts >= 0) & (pts < 1)).all()
    again = unit_points(Design(sampler=sampler, samples=n, dims=tuple(DIMENSIONS), seed=42))
    other = unit_points(Design(sampler=sampler, samples=n, dims=tuple(DIMENSIONS), seed=43))
    assert np.array_equal(pts, again) and not np.array_equal(pts, other)
    # both put exactly one point in each of the 64 strata of every dimension (Sobol: a
    # (t, m, s)-net with 2^6 points, kept by the digital shift)
    for k in range(6):
        assert sorted(np.floor(pts[:, k] * n).astype(int)) == list(range(n))


def test_sampled_design_runs_and_fits_interactions(tmp_path):
    s = BenchSettings(tasks=("nav",), methods=("full",),
                      design=parse_design(["loss,bandwidth,latency"], "lhs:60"), episodes=1)
    res = run_bench(s)
    joint = [r for r in res.episodes if "+" in r.impairment]
    assert len(joint) == 60
    write_results(res, tmp_path)
    table = sampled_interactions(load_results(tmp_path))
    assert table is not None and len(table.rows) == 3
    assert {row[3] for row in table.rows} == {" x ".join(p) for p in itertools.combinations(
        ("latency", "loss", "bandwidth"), 2)}


def test_cli_grid_and_sample(tmp_path):
    from typer.testing import CliRunner

    from agentcomm.cli import app

    args = ["bench", "--task", "nav", "--method", "full", "--episodes", "1",
            "--grid", "loss,conflict"]
    a = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "a")])
    b = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "b")])
    assert a.exit_code == 0 and b.exit_code == 0, a.output
    assert (tmp_path / "a/results.csv").read_bytes() == (tmp_path / "b/results.csv").read_bytes()
    settings = json.loads((tmp_path / "a/settings.json").read_text())["settings"]
    assert settings["design"]["blocks"] == [["loss", "conflict"]]
    for bad, msg in ((["--grid", "loss"], "two or more"), (["--sample", "lhs"], "KIND:N"),
                     (["--grid", "loss,bandwidth", "--sweep", "loss"], "replace --sweep")):
        r = CliRunner().invoke(app, ["bench", "--task", "nav", "--method", "full", *bad])
        assert r.exit_code == 2 and msg in " ".join(r.output.split()), r.output


def test_interaction_matrix_holds_each_pairs_mean_multiplicative_residual(tmp_path):
    from agentcomm.report.joint import interaction_matrix, pair_residuals

    s = BenchSettings(tasks=("nav",), methods=("full",), episodes=1,
                      design=parse_design(["loss,bandwidth", "loss,conflict"]))
    grids = pair_grids(run_bench(s))
    assert {(g.a, g.b) for g in grids} == {("loss", "bandwidth"), ("loss", "conflict")}
    fig = interaction_matrix(grids, tmp_path)
    assert fig.png is not None and fig.png.stat().st_size > 5_000
    res = pair_residuals(grids)
    for g in grids:
        cell = g.mean[3, 4] - g.mean[3, 0] * g.mean[0, 4] / g.mean[0, 0]
        assert np.isclose(cell, (g.mean - g.multiplicative)[3, 4])
        assert res[("full", g.a, g.b)] == pytest.approx(
            np.mean((g.mean - g.multiplicative)[1:, 1:]))
