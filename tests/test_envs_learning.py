"""The worked example of docs/learning.md runs (on a tiny budget) and its trained policy is a
valid plug-in for ``bench --policy``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import write_results
from agentcomm.bench.sweep import run_bench
from agentcomm.checker import check_policy

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def nav_cem(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    import nav_cem

    return nav_cem


def test_training_script_runs_on_a_tiny_budget(nav_cem, tmp_path):
    pytest.importorskip("pettingzoo", reason="needs the envs extra: pip install -e '.[envs]'")
    out = tmp_path / "w.json"
    assert nav_cem.main(["--iterations", "1", "--population", "3", "--episodes", "1",
                         "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["weights"]) == nav_cem.N_WEIGHTS and len(doc["best_fitness"]) == 1
    assert "row independence" in check_policy(nav_cem.Linear(doc["weights"]))


def test_the_committed_trained_policy_runs_in_bench_and_is_drawn(nav_cem, tmp_path):
    """The shipped weights load through --policy, pass check_policy, and the figure script
    draws bench runs of it beside the scripted policy."""
    assert "determinism" in check_policy("nav_cem:Trained")
    runs = []
    for policy in ("scripted", "nav_cem:Trained"):
        s = BenchSettings(tasks=("nav",), methods=("full",), sweep=("loss",), episodes=2,
                          policy=policy)
        res = run_bench(s)
        write_results(res, tmp_path / policy.replace(":", "-"))
        runs.append(tmp_path / policy.replace(":", "-"))
        perf = np.array([r.performance for r in res.episodes])
        assert perf.max() > 0  # it reaches waypoints
    sys.path.insert(0, str(EXAMPLES))
    try:
        import nav_cem_figure
    finally:
        sys.path.remove(str(EXAMPLES))
    png = nav_cem_figure.plot(runs, tmp_path / "curves.png")
    assert png.stat().st_size > 10_000
    policy, curves = nav_cem_figure.curves(runs[1])
    assert policy == "nav_cem:Trained" and len(curves[("full", "loss")]) == 11
