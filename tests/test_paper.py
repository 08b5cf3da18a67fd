"""``agentcomm paper`` at 2 episodes per condition: every experiment's figure and table."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.report.paper import JOINT_LOSSES, LAMBDA_SCENES, LAMBDAS, PaperPlan

runner = CliRunner()


def check_png(path: Path) -> None:
    """A valid PNG of sensible size, with its SVG beside it."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    w, h = struct.unpack(">II", data[16:24])
    assert 300 <= w <= 6000 and 200 <= h <= 4000, (path, w, h)
    assert "<svg" in path.with_suffix(".svg").read_text()[:2000]


@pytest.fixture(scope="module")
def paper_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    r = runner.invoke(app, ["paper", "--out", str(out), "--episodes", "2", "--html"])
    assert r.exit_code == 0, r.output
    return out


def rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_paper_figures(paper_dir):
    rep = paper_dir / "report"
    md = (rep / "report.md").read_text()
    for name in ("robustness_cp", "robustness_nav", "robustness_search", "npd_heatmap",
                 "rank_plot", "radar", "failure_modes", "lambda_ablation", "joint_grid"):
        check_png(rep / "figures" / f"{name}.png")
        assert f"figures/{name}.png" in md
    assert "What this report lacks" not in md
    page = (rep / "report.html").read_text(encoding="utf-8")
    assert page.count('src="data:image/png;base64,') == 9


def test_paper_tables(paper_dir):
    t = paper_dir / "report" / "tables"
    ge = rows(t / "gilbert_elliott.csv")
    assert ge[0] == ["method", "mean loss", "Bernoulli", "GE b = 0", "GE b = 0.9",
                     "b 0.9 − b 0"]
    assert [r[:2] for r in ge[1:]] == [[m, f"{p} %"] for m in ("Full-Comm", "ResilientComm")
                                       for p in (0, 40, 80)]
    budget = rows(t / "budget.csv")
    assert len(budget) == 1 + 5 and len(budget[0]) == 1 + 6 + 1
    for k in range(len(LAMBDA_SCENES)):
        lam = rows(t / f"lambda_ablation_{k}.csv")
        assert lam[0] == ["method", "stale 0", "stale 4", "stale 8", "stale 12", "stale 20",
                          "AURC %"]
        assert len(lam) == 1 + len(LAMBDAS) + 1
    joint = rows(t / "joint_grid.csv")
    assert len(joint) == 1 + 5 * len(JOINT_LOSSES) and len(joint[0]) == 2 + 11
    rt = rows(t / "runtime.csv")
    assert rt[1][0].startswith("main sweep") and int(rt[1][1]) == 3 * 5 * 6 * 11 * 2
    for name in ("standard_r1_clean", "standard_r2_npd", "standard_r3_curve",
                 "standard_r4_rank", "standard_r5_load",
                 "clean", "npd_max", "mean_npd", "aurc", "load", "rank_stability",
                 "failures_cp", "failures_nav", "failures_search", "failures_all"):
        assert (t / f"{name}.csv").exists(), name


def test_paper_outputs(paper_dir):
    doc = json.loads((paper_dir / "paper.json").read_text())
    assert doc["main_sweep_episodes"] == 3 * 5 * 6 * 11 * 2
    assert doc["main_sweep_seconds"] > 0
    assert (paper_dir / "main" / "results.csv").exists()
    assert (paper_dir / "report" / "standard.md").read_text().count("### R") == 5
    for exp in ("gilbert_elliott", "budget", "lambda_ablation", "joint_grid"):
        assert len(rows(paper_dir / exp / "results.csv")) > 1


def test_total_episodes_counts_the_plan():
    assert PaperPlan(episodes=30).total_episodes() > 29_700


def test_paper_refuses_bad_episodes(tmp_path):
    r = runner.invoke(app, ["paper", "--out", str(tmp_path), "--episodes", "0"])
    assert r.exit_code == 2
    assert "--episodes" in r.output
