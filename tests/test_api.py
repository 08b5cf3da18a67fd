"""The Python API (docs/api.md): the CLI's settings, tables with and without pandas, figures,
and the notebook-style example the docs ship."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentcomm import api
from agentcomm.cli import app
from agentcomm.settings import SettingsError

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(task="nav", method=["full", "no-comm"], loss=0.5, episodes=3)


def test_results_equal_the_cli_episode_for_episode():
    res = api.bench(**SMALL)
    r = CliRunner().invoke(app, ["bench", "--task", "nav", "--method", "full", "--method",
                                 "no-comm", "--loss", "0.5", "--episodes", "3", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["settings"] == json.loads(json.dumps(res.as_dict()["settings"]))
    assert [e["performance"] for e in doc["episodes"]] == \
        [e.performance for e in res.raw.episodes]


@pytest.mark.parametrize("options,message", [
    (dict(loss=8), "--loss (a fraction: 0.8 = 80 %) 8 is out of range"),
    (dict(burst=0.5), "--burst 0.5 shapes the loss of --loss, which is 0"),
    (dict(task="foo"), "unknown task 'foo'"),
    (dict(param=["resilient.lambda=0.5"], method="full"), "--param names method(s) resilient"),
    (dict(lossy=0.5), "unknown channel option(s) lossy"),
])
def test_the_same_refusals_as_the_cli(options, message):
    with pytest.raises(SettingsError) as exc:
        api.settings(**options)
    assert message in str(exc.value)


def test_settings_accept_the_cli_forms_and_plain_python_ones():
    a = api.settings(task="nav", method="resilient", param=["resilient.lambda=0.5"])
    b = api.settings(task=["nav"], method=("resilient",), param={"resilient": {"lambda": 0.5}})
    assert a == b and a.method_params == {"resilient": {"lambda": 0.5}}
    assert api.settings().tasks == ("cp", "nav", "search")  # bench's defaults: all


def test_tables_are_dataframes_with_pandas():
    pd = pytest.importorskip("pandas", reason="pandas (the test extra) makes the DataFrames")
    res = api.bench(**SMALL)
    s = res.summary
    assert isinstance(s, pd.DataFrame) and len(s) == 4
    lossy = s[(s.method == "full") & (s.impairment != "clean")].iloc[0]
    assert lossy["npd"] == pytest.approx(next(r.npd for r in res.raw.summary
                                              if r.method == "full" and r.level is None))
    assert isinstance(res.episodes, pd.DataFrame) and len(res.episodes) == 12


def test_tables_are_dicts_of_columns_without_pandas(monkeypatch):
    monkeypatch.setattr(api, "_pandas", lambda: None)  # as if pandas were not installed
    res = api.bench(**SMALL)
    cols = res.summary
    assert isinstance(cols, dict) and len(cols["mean"]) == 4
    assert cols["method"] == [r.method for r in res.raw.summary]
    assert len(res.episodes["seed"]) == 12


def test_one_episode_has_no_confidence_interval():
    res = api.bench(task="nav", method="full", episodes=1)
    assert all(math.isnan(r.ci95) and math.isnan(r.std) for r in res.raw.summary)


def test_save_and_load_round_trip(tmp_path):
    res = api.bench(**SMALL)
    res.save(tmp_path / "r")
    back = api.load(tmp_path / "r")
    assert [e.performance for e in back.raw.episodes] == [e.performance for e in res.raw.episodes]
    assert CliRunner().invoke(app, ["report", str(tmp_path / "r"), "--no-failures"]).exit_code \
        == 0


def test_figures_of_fixed_conditions_and_of_a_sweep(tmp_path):
    fixed = api.bench(**SMALL).figures(tmp_path / "fixed")
    assert {p.suffix for p in fixed["summary"]} == {".png", ".svg"}
    assert all(p.stat().st_size > 1000 for p in fixed["summary"])
    sweep = api.bench(task="nav", method=["full", "resilient"], sweep="loss", episodes=2)
    figs = sweep.figures(tmp_path / "sweep")
    assert "summary" in figs and "robustness_nav" in figs


def test_the_notebook_example_runs(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(ROOT / "docs" / "examples" / "notebook.py"),
                        str(tmp_path)], capture_output=True, text=True, timeout=300, env=env,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "FullComm loses" in r.stdout and "refused: --loss" in r.stdout
    assert (tmp_path / "results" / "summary.csv").exists()
    assert (tmp_path / "figures" / "summary.png").exists()
    assert (tmp_path / "figures" / "nav-loss.png").exists()
