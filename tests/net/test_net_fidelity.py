"""The timing-fidelity monitor under deliberate CPU starvation (issue 11): a realtime run in
which a role is stopped (SIGSTOP) for a few hundred milliseconds mid-episode flags every
episode in flight at the stop, and ``--strict-timing`` makes ``up`` exit 3.

Only that is asserted (a loaded host may flag more, never fewer); that an on-time schedule is
not flagged is shown in virtual time (tests/test_fidelity.py).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from net_helpers import TAG, role_processes

from agentcomm.protocol.framing import is_frame, unpack_frame
from agentcomm.transport.keys import new_run_id
from agentcomm.transport.session import Endpoints, free_port, open_session
from agentcomm.wire import decode_control

pytestmark = [pytest.mark.net]

MODULE = {"proxy": "channel_proxy", "agent": "agents"}


def _client(endpoint: str, proc: subprocess.Popen):
    deadline = time.monotonic() + 60
    while True:  # the router is `up` itself: wait until it listens
        try:
            return open_session(Endpoints(mode="client", connect=(endpoint,)))
        except Exception:  # noqa: BLE001 - not listening yet
            if time.monotonic() > deadline or proc.poll() is not None:
                raise
            time.sleep(0.2)


@pytest.mark.parametrize("role", ["proxy", "agent"])
def test_a_stopped_role_flags_the_episodes_it_covers(role, no_orphans) -> None:
    run, endpoint = new_run_id(), f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--episodes", "2", "--concurrency", "2", "--clock", "realtime", "--run", run,
         "--listen", endpoint, "--json", "--no-record", "--strict-timing"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200"})
    inflight: list[list[int]] = []
    mid = threading.Event()

    def on_progress(sample) -> None:
        raw = sample.payload.to_bytes()
        for m in (unpack_frame(raw) if is_frame(raw) else [raw]):
            body = decode_control(m)[1]
            if len(body.get("inflight", [])) == 2 and all(
                    3 <= step <= 30 for _, step in body["inflight"]):  # both mid-episode
                inflight[:] = body["inflight"]
                mid.set()

    session = _client(endpoint, proc)
    stopped = None
    try:
        sub = session.declare_subscriber(f"agentcomm/{run}/ctl/progress", on_progress)
        assert mid.wait(90), f"episodes did not reach mid-episode (up exited {proc.poll()})"
        sub.undeclare()
        pids = [pid for pid, cmd in role_processes(os.environ[TAG])
                if f" -m {MODULE[role]} " in f"{cmd} "]
        assert pids, f"no {role} process of this run"
        stopped = pids[0]
        os.kill(stopped, signal.SIGSTOP)
        time.sleep(0.3)  # the fault itself: 300 ms without CPU (nothing is timed by it)
    finally:
        if stopped is not None:
            os.kill(stopped, signal.SIGCONT)
        session.close()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, f"up exited {proc.returncode}, expected 3:\n{err[-2000:]}"
    doc = json.loads(out)
    assert doc["fidelity_ok"] is False
    for episode, _ in inflight:
        row = doc["episodes"][episode]
        assert row["timing_flagged"], row
        assert row["max_lateness_ms"] >= 100.0, row
        if role == "proxy":
            assert row["late_copies"] > 0, row
        else:
            assert row["late_actions"] > 0, row
    f = doc["fidelity"]
    assert f["flagged_episodes"] >= len(inflight) and f["max_lateness_ms"] >= 100.0
