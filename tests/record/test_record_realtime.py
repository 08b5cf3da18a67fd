"""Realtime recordings: the step in which a released copy is used is inferred from its
release time and the receivers' action deadlines."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.trace import realtime_arrivals

MS = 1_000_000


def _tx(step, copy=0, event="sent"):
    return {"link": "coordinator:agent1", "sender": 0xFFFE, "receiver": 1, "step": step,
            "copy": copy, "event": event}


def test_arrival_is_the_first_deadline_after_the_release():
    obs = [0, 40 * MS, 80 * MS, 120 * MS]  # steps tick every 40 ms; deadline at +30 ms
    tx = [_tx(0), _tx(1), _tx(2), _tx(2, copy=1), _tx(3, event="dropped")]
    releases = [(5 * MS, 0xFFFE, 1, 0, 0),    # in time for step 0
                (75 * MS, 0xFFFE, 1, 1, 0),   # misses step 1's deadline (70 ms): step 2
                (90 * MS, 0xFFFE, 1, 2, 0),   # step 2 (deadline 110 ms)
                (95 * MS, 0xFFFE, 1, 2, 0),   # a repeat of it: counted once
                (500 * MS, 0xFFFE, 1, 0, 0)]  # a stale re-publication of an old copy
    got = realtime_arrivals(tx, releases, obs, 40 * MS, 4, deadline=0.75)
    by = {(x["send_step"], x["copy"]): x["step"] for x in got}
    # Copy 1 of step 2 was never released: it is never used (arrival past the episode).
    assert by == {(0, 0): 0, (1, 0): 2, (2, 0): 2, (2, 1): 4}


@pytest.mark.net
@pytest.mark.slow
def test_realtime_run_replays_from_its_recording(tmp_path):
    path = tmp_path / "rt.mcap"
    up = subprocess.run(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--loss", "0.3", "--latency-ms", "60", "--episodes", "1", "--clock", "realtime",
         "--record", str(path)], capture_output=True, text=True, timeout=120,
        env={**os.environ, "COLUMNS": "200"})
    assert up.returncode == 0, up.stderr[-2000:]
    res = CliRunner().invoke(app, ["replay", str(path), "--json"])
    doc = json.loads(res.stdout)
    eps = doc["episodes"]
    assert len(eps) == 2 and all(e["recorded"] is not None for e in eps)
    # A realtime episode replays exactly unless the host changed what was delivered or when
    # agents acted (a copy released or received a step off, a late action), and then the
    # run's fidelity monitor flagged it (issue 11): an unflagged mismatch is a defect, and a
    # busy machine may flag any number.  The same rule as the realtime conformance test.
    assert all(e["match"] or e["timing_flagged"] for e in eps), eps
    info = CliRunner().invoke(app, ["info", str(path), "--json"])
    links = json.loads(info.stdout)["links"]
    assert sum(s["dropped_loss"] for s in links.values()) > 0  # decisions were recorded
