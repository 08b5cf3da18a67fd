"""Decisions on record in networked runs (issue 12): the agents and the coordinator report
what they decided, the proxy records it as the in-process recorder does, and ``analyze``
reads it (lockstep and realtime)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.methods import make_method
from agentcomm.record.reader import Recording
from agentcomm.record.trace import record_in_process
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.wire import COORDINATOR

pytestmark = [pytest.mark.net, pytest.mark.slow]


def _up(cwd, run, *args):
    proc = subprocess.run(
        [sys.executable, "-m", "agentcomm.cli", "up", "--run", run, *args],
        capture_output=True, text=True, timeout=180, cwd=cwd,
        env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return Recording.load(cwd / "runs" / f"{run}.mcap")


def _rows(ep) -> list[dict]:
    return sorted(({k: v for k, v in x.items() if k != "episode"} for x in ep.decisions),
                  key=lambda x: (x["step"], x["node"]))


def _every_node_and_step(ep) -> None:
    task = make_task(ep.start["task"]["name"])
    nodes = list(range(task.n_agents)) + ([] if task.name == "cp" else [COORDINATOR])
    assert sorted((x["step"], x["node"]) for x in ep.decisions) == sorted(
        (t, n) for t in range(task.n_steps) for n in nodes)


def _analyze(path) -> tuple[dict, str]:
    res = CliRunner().invoke(app, ["analyze", str(path), "--json", "--no-tags-file"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), res.stderr


def test_lockstep_decisions_equal_the_in_process_recording(tmp_path):
    rec = _up(tmp_path, "decls", "--task", "nav", "--task", "cp", "--method", "full",
              "--episodes", "1", "--concurrency", "4", "--loss", "0.4", "--latency-ms", "40")
    assert len(rec.episodes) == 4  # 2 tasks x (clean, condition)
    for eid, ep in rec.episodes.items():
        _every_node_and_step(ep)
        start = ep.start
        ref = tmp_path / f"inproc-{eid}.mcap"
        record_in_process(make_task(start["task"]["name"], **start["task"]["settings"]),
                          make_method(start["method"]["name"], **start["method"]["params"]),
                          [ChannelSettings.from_dict(start["channel"])], [start["seed"]], ref)
        assert _rows(ep) == _rows(Recording.load(ref).episodes[0]), eid
    res = CliRunner().invoke(app, ["replay", str(rec.path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)["episodes"]
    assert all(e["match"] and e["compared"]["decisions"] > 0 for e in doc)
    analysis, err = _analyze(rec.path)
    assert analysis["decisions"] == {"recorded": [0, 1, 2, 3], "replay": []}


def test_realtime_analyze_reads_the_recorded_decisions(tmp_path):
    rec = _up(tmp_path, "decrt", "--task", "nav", "--method", "full", "--episodes", "1",
              "--loss", "0.5", "--clock", "realtime")
    assert len(rec.episodes) == 2
    for ep in rec.episodes.values():
        assert ep.start["clock"] == "realtime"
        _every_node_and_step(ep)
    analysis, _ = _analyze(rec.path)
    assert analysis["decisions"] == {"recorded": [0, 1], "replay": []}
    res = CliRunner().invoke(app, ["analyze", str(rec.path), "--no-tags-file"])
    assert res.exit_code == 0 and "decisions: read from the recording (2 episodes)" in res.stderr


def test_a_recording_without_decisions_analyzes_from_a_replay(tmp_path):
    rec = _up(tmp_path, "decnone", "--task", "nav", "--episodes", "1", "--loss", "0.4",
              "--record-exclude", "/agentcomm/decisions")
    assert rec.episodes and not any(ep.decisions for ep in rec.episodes.values())
    analysis, err = _analyze(rec.path)
    assert analysis["decisions"]["recorded"] == []
    assert sorted(analysis["decisions"]["replay"]) == sorted(rec.episodes)
    res = CliRunner().invoke(app, ["analyze", str(rec.path), "--no-tags-file"])
    assert res.exit_code == 0 and "recomputed by a replay" in res.stderr
