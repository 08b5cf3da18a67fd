"""`agentcomm up` records by default; its recordings replay exactly (every task and method)
and can be analysed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from foxglove_check import check_file
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.reader import Recording
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]


def _up(cwd, *args):
    proc = subprocess.run(
        [sys.executable, "-m", "agentcomm.cli", "up", "--run", "rectest", *args],
        capture_output=True, text=True, timeout=180, cwd=cwd,
        env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def test_up_records_by_default_and_the_file_replays(tmp_path):
    _up(tmp_path, "--task", "all", "--method", "all", "--episodes", "1", "--concurrency", "4",
        "--loss", "0.3", "--latency-ms", "40", "--stale-steps", "2")
    path = tmp_path / "runs" / "rectest.mcap"
    assert path.exists()
    rec = Recording.load(path)
    assert rec.status.finished and rec.run["mode"] == "networked" and rec.run["run"] == "rectest"
    # tasks x (methods that send x (clean, condition) + no-comm once: it sends nothing, so it
    # runs once, on a quiet channel, and is reported under each condition, as in bench)
    assert len(rec.episodes) == 3 * (4 * 2 + 1)
    silent = [ep for ep in rec.episodes.values() if ep.start["method"]["name"] == "no-comm"]
    assert len(silent) == 3
    assert all(ChannelSettings.from_dict(ep.start["channel"]).is_clean() for ep in silent)
    for ep in rec.episodes.values():
        task, method = ep.start["task"]["name"], ep.start["method"]["name"]
        assert ep.end["scores"]["performance"] is not None
        assert len(ep.truth) == (20 if task == "cp" else 50)  # one per step
        copies = {"no-comm": 0, "resilient": 2}.get(method, 1)
        if method != "event":
            links = 12 if task == "cp" else 4
            assert len(ep.tx) == len(ep.truth) * links * copies
    counts = check_file(path)  # every channel decodes in Foxglove, every task and method
    assert sum(counts.values()) == rec.status.messages
    runner = CliRunner()
    res = runner.invoke(app, ["info", str(path)])
    assert res.exit_code == 0, res.output
    assert "latency_ms=40.0,loss=0.3,stale_steps=2" in res.stdout
    assert "27 in 27 conditions" in res.stdout
    res = runner.invoke(app, ["replay", str(path), "--json"])
    assert res.exit_code == 0, res.output
    eps = json.loads(res.stdout)["episodes"]
    assert len(eps) == 27 and all(e["match"] for e in eps)
    res = runner.invoke(app, ["analyze", str(path), "--json", "--no-tags-file"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert {f["condition"] for f in doc["frequencies"]} == {
        "clean", "latency_ms=40.0,loss=0.3,stale_steps=2"}
    assert {f["task"] for f in doc["frequencies"]} == {"cp", "nav", "search"}


def test_no_record(tmp_path):
    _up(tmp_path, "--task", "nav", "--episodes", "1", "--no-record")
    assert not (tmp_path / "runs").exists()
