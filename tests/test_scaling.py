"""Team-size scaling (issue 14): ``bench --agents A --agents B`` and its report."""

from __future__ import annotations

from typer.testing import CliRunner

from agentcomm.bench.scaling import load_scaling
from agentcomm.cli import app

BASE = ["bench", "--task", "nav", "--task", "cp", "--method", "full", "--method", "resilient",
        "--episodes", "2", "--loss", "0.3"]


def test_each_team_size_equals_its_single_run_and_reports(tmp_path):
    r = CliRunner().invoke(app, [*BASE, "--agents", "2", "--agents", "8", "--out",
                                 str(tmp_path / "scale")])
    assert r.exit_code == 0, r.output
    for n in (2, 8):
        single = tmp_path / f"single-{n}"
        assert CliRunner().invoke(app, [*BASE, "--agents", str(n), "--out",
                                        str(single)]).exit_code == 0
        for name in ("results.csv", "summary.csv", "settings.json"):
            assert (tmp_path / f"scale/agents-{n}" / name).read_bytes() == (
                single / name).read_bytes()
    runs = load_scaling(tmp_path / "scale")
    assert [x.settings.n_agents for x in runs] == [2, 8]
    lines = (tmp_path / "scale/scaling.csv").read_text().splitlines()
    assert lines[0].startswith("task,method,impairment,level,condition,n_agents")
    assert len(lines) == 1 + 2 * 2 * 2 * 2  # sizes x tasks x methods x (clean, loss)
    # NAV's messages per step grow with N (one link per agent), CP's as N (N - 1)
    msgs = {(row.split(",")[0], row.split(",")[5], row.split(",")[4]): float(row.split(",")[9])
            for row in lines[1:]}
    assert msgs[("nav", "8", "clean")] == 4 * msgs[("nav", "2", "clean")]
    assert msgs[("cp", "8", "clean")] == 28 * msgs[("cp", "2", "clean")]
    r = CliRunner().invoke(app, ["report", str(tmp_path / "scale")])
    assert r.exit_code == 0, r.output
    report = (tmp_path / "scale/report/report.md").read_text()
    assert "scaling_nav.png" in report and "scaling_cp.png" in report
    assert (tmp_path / "scale/report/figures/scaling_cp.png").stat().st_size > 10_000


def test_scaling_refusals(tmp_path):
    for extra, msg in ((["--agents", "2", "--agents", "2", "--out", str(tmp_path)], "repeats"),
                       (["--agents", "2", "--agents", "4"], "--out DIR"),
                       (["--agents", "2", "--agents", "4", "--json"], "--out DIR"),
                       (["--agents", "2", "--agents", "0", "--out", str(tmp_path)],
                        "valid range is 1 to 250")):
        r = CliRunner().invoke(app, [*BASE, *extra])
        assert r.exit_code == 2 and msg in " ".join(r.output.split()), (extra, r.output)
