"""Failure handling: killing a role mid-episode makes ``up`` exit non-zero within seconds,
naming the role, its pid, the episode and the step; nothing hangs; no process is left."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from net_helpers import killed_on_exit, role_children

pytestmark = [pytest.mark.net, pytest.mark.slow]


def _children_of(pid: int) -> dict[str, int]:
    """{'agent 2': pid, 'proxy': pid, ...} of the role processes started by ``pid``."""
    return {name: child for child, name, _ in role_children(pid)}


class Run:
    """``agentcomm up`` in the background on a known endpoint and run id."""

    def __init__(self) -> None:
        from agentcomm.transport.keys import new_run_id
        from agentcomm.transport.session import free_port
        self.run = new_run_id()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--episodes", "500",
             "--concurrency", "2", "--timeout", "10", "--run", self.run,
             "--listen", self.endpoint, "--no-record"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "COLUMNS": "250"})

    def wait_running(self, n: int = 7) -> dict[str, int]:
        """Wait until an episode has completed and more are in flight (the environment's
        progress reports, heard over Zenoh); returns the role pids."""
        import threading

        from net_helpers import client_session

        from agentcomm.transport.keys import Keys
        from agentcomm.wire import decode_control

        running = threading.Event()

        def seen(sample) -> None:
            _, body = decode_control(sample.payload.to_bytes())
            if body.get("done", 0) >= 1 and body.get("inflight"):
                running.set()

        session = client_session(self.endpoint, self.proc)
        try:
            sub = session.declare_subscriber(Keys(self.run).ctl("progress"), seen)
            ok = running.wait(60)
            sub.undeclare()
        finally:
            session.close()
        if not ok or self.proc.poll() is not None:
            self.proc.kill()
            raise AssertionError(f"episodes did not start: {self.proc.communicate()}")
        kids = _children_of(self.proc.pid)
        assert len(kids) == n, kids
        return kids


@pytest.mark.parametrize("victim", ["agent 2", "proxy"])
def test_killing_a_role_stops_up(victim: str, no_orphans) -> None:
    run = Run()
    with killed_on_exit(run.proc) as up:
        kids = run.wait_running()
        pid = kids[victim]
        killed = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        _, err = up.communicate(timeout=60)
        elapsed = time.monotonic() - killed
    assert up.returncode not in (0, None)
    # A bound against hangs, not a speed figure (idle: 1-3 s): the environment's account, up
    # to ACCOUNT_S, then stopping the others (3 s grace), on a host loaded many times over.
    assert elapsed < 30, f"up took {elapsed:.1f} s to notice"
    text = " ".join(err.split())
    assert victim in text and f"pid {pid}" in text, text
    assert re.search(r"episode \d+ at step \d+", text), text


def test_ctrl_c_stops_everything(no_orphans) -> None:
    run = Run()
    with killed_on_exit(run.proc) as up:
        run.wait_running()
        up.send_signal(signal.SIGINT)
        _, err = up.communicate(timeout=60)
    assert up.returncode == 130, err
    assert "interrupted" in err


def test_missing_role_times_out_clearly(no_orphans) -> None:
    """Roles not started here and never started elsewhere: a clear timeout, not a hang.
    (Part of the roles shares the run with roles elsewhere: they need one run key, or
    --insecure; without either, up says so at once, issue 10.)"""
    base = [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--roles",
            "env,proxy", "--timeout", "2", "--no-record"]
    env = {**os.environ, "COLUMNS": "250"}
    env.pop("AGENTCOMM_RUN_KEY", None)
    nokey = subprocess.run(base, capture_output=True, text=True, timeout=60, env=env)
    assert nokey.returncode == 2 and "--run-key" in nokey.stderr, nokey.stderr
    up = subprocess.run(base + ["--insecure"], capture_output=True, text=True, timeout=60,
                        env=env)
    assert up.returncode == 1
    text = " ".join(up.stderr.split())
    assert "timed out waiting for roles" in text and "agent 0" in text, text


def test_killing_up_itself_leaves_no_process(no_orphans) -> None:
    """SIGKILL of the supervisor: its children notice (parent pid watch) and exit."""
    run = Run()
    up = run.proc
    try:
        kids = run.wait_running()
        up.kill()
        up.communicate(timeout=60)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(
                Path(f"/proc/{pid}").exists() and
                Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
                for pid in kids.values()):
            time.sleep(0.1)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    # no_orphans checks (and fails on) anything left
