"""Faults mid-episode: every role killed (SIGKILL) or frozen (SIGSTOP) while a recorded
``agentcomm up`` run is in flight.

For each: ``up`` ends within the liveliness lease plus a few seconds, exits non-zero
with a message naming the role (and its pid), no process of the run is left, and the
recording is either finished or recoverable with every complete chunk (counted here
independently with the mcap stream reader) kept.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from deploy_helpers import free_port, messages_of, zenoh_client

from agentcomm.transport.session import lease_ms

pytestmark = [pytest.mark.net, pytest.mark.slow]

LEASE_S = lease_ms() / 1000  # the lease the roles get (tests/conftest.py sets it)
#: How long after the signal ``up`` may take: the lease, then stopping the others (measured:
#: 1-2 s after SIGKILL, 2.2-2.6 s after SIGSTOP), with slack for a loaded 2-core machine.
LIMIT_S = LEASE_S + 6.0
LABEL = {"env": "env", "coordinator": "coordinator", "agent": "agent 1", "proxy": "proxy"}


def complete_chunks(path: Path) -> tuple[int, int]:
    """(complete chunks, messages in them) of a possibly cut MCAP file, read with the mcap
    library's stream reader and CRC checks, independently of agentcomm.record."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk
    chunks = msgs = 0
    if not path.exists():
        return 0, 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)
                    chunks += 1
                    msgs += sum(isinstance(r, Message) for r in inner)
                elif isinstance(rec, Message):
                    msgs += 1
        except Exception:  # noqa: BLE001 - the cut end of a killed writer
            pass
    return chunks, msgs


class Up:
    """``agentcomm up --record`` in the background, watched over Zenoh."""

    def __init__(self, procs, tmp_path: Path) -> None:
        self.run = procs.run_id("fault")
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.record = tmp_path / "run.mcap"
        self.proc = procs.start("up", [
            "up", "--task", "nav", "--method", "resilient", "--loss", "0.2", "--episodes",
            "400", "--concurrency", "2", "--timeout", "10", "--run", self.run, "--listen",
            self.endpoint, "--record", str(self.record)])

    def wait_running(self) -> dict[str, int]:
        """Once an episode is past its second step and the recording has a complete chunk:
        {role: pid} from the liveliness tokens (``alive/<role>/<id>/<pid>``)."""
        from agentcomm.wire import decode_control
        running = threading.Event()

        def seen(sample) -> None:
            for m in messages_of(sample.payload.to_bytes()):
                _, body = decode_control(m)
                if any(step >= 2 for _, step in body.get("inflight", [])):  # mid-episode
                    running.set()

        deadline = time.monotonic() + 60
        while True:  # the router is `up` itself: wait until it listens
            try:
                session = zenoh_client(self.endpoint, timeout_ms=1000)
                break
            except Exception:  # noqa: BLE001
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.2)
        try:
            sub = session.declare_subscriber(f"agentcomm/{self.run}/ctl/progress", seen)
            ok = running.wait(60)
            sub.undeclare()
            # ... and the recorder has written a complete chunk (it flushes every second):
            # what the test then checks is that no complete chunk is lost.
            while ok and complete_chunks(self.record)[0] < 1:
                if time.monotonic() > deadline + 30:
                    raise AssertionError("the recorder wrote no complete chunk in time")
                time.sleep(0.1)
            pids = {}
            for reply in session.liveliness().get(f"agentcomm/{self.run}/alive/**",
                                                  timeout=5):
                if reply.ok is not None:
                    role, ident, pid = str(reply.ok.key_expr).split("/alive/")[1].split("/")[:3]
                    pids[role if role != "agent" else f"agent {ident}"] = int(pid)
        finally:
            session.close()
        assert ok, f"episodes did not start (up exited {self.proc.poll()})"
        return pids


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGSTOP"])
@pytest.mark.parametrize("role", ["env", "coordinator", "agent", "proxy"])
def test_a_killed_or_frozen_role_ends_up_cleanly(role, sig, procs, tmp_path) -> None:
    up = Up(procs, tmp_path)
    pids = up.wait_running()
    label = LABEL[role]
    pid = pids[label]
    hit = time.monotonic()
    os.kill(pid, getattr(signal, sig))
    try:
        up.proc.wait(timeout=LIMIT_S + 20)
    except subprocess.TimeoutExpired:
        pytest.fail(f"up did not end within {LIMIT_S + 20:.0f} s of {sig} to {label}")
    took = time.monotonic() - hit
    print(f"{sig} {label}: up ended {took:.1f} s after the signal")
    err = " ".join(procs.log("up").split())
    assert up.proc.returncode not in (0, None), err
    assert took < LIMIT_S, f"up took {took:.1f} s after {sig} to {label}: {err}"
    assert label in err and f"pid {pid}" in err, err
    assert "episode" in err, err
    # The victim is gone too (a frozen child is killed, never left stopped).
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            break
        if state == "Z":
            break
        time.sleep(0.1)
    else:
        pytest.fail(f"{label} (pid {pid}) is still there after up ended")
    # The recording: finished, or recoverable with every complete chunk.
    from agentcomm.record.reader import has_footer
    from agentcomm.record.recover import recover
    assert up.record.exists()
    chunks, msgs = complete_chunks(up.record)
    assert chunks >= 1, "nothing was recorded"
    if has_footer(up.record):
        return
    res = recover(up.record, tmp_path / "fixed.mcap")
    assert res.status.chunks == chunks, (res.status, chunks)
    assert res.messages >= msgs, (res.messages, msgs)
    assert has_footer(res.output)
    assert complete_chunks(res.output)[1] == res.messages
    print(f"{sig} {label}: up ended {took:.1f} s after the signal; recording "
          f"{'recovered' if res else 'finished'}: {chunks} chunks, {res.messages} messages")


# --- a proxy restarted within a run (roles started by hand, as on a LAN) -----------------------

def _hand_run(procs, tmp_path, env_args: list[str], timeout: str = "15"):
    """router, proxy (recording a.mcap), coordinator, four agents and the environment of one
    run on loopback; returns (run, endpoint, common options, the env process)."""
    from deploy_helpers import wait_port
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep])
    wait_port(port)
    run = procs.run_id("restart")
    common = ["--run", run, "--connect", ep, "--timeout", timeout]
    procs.start("proxy", ["proxy", *common, "--loss", "0.2", "--record",
                          str(tmp_path / "a.mcap")])
    procs.start("coordinator", ["coordinator", *common])
    for a in range(4):
        procs.start(f"agent{a}", ["agent", "--id", str(a), *common])
    env = procs.start("env", ["env", *common, *env_args], stdout=subprocess.PIPE)
    return run, ep, common, env


def _watch(ep: str, run: str):
    """A session that records ctl/progress and ctl/failed of the run."""
    from agentcomm.wire import decode_control
    seen = {"progress": [], "failed": []}
    session = zenoh_client(ep)

    def on(sample) -> None:
        what = str(sample.key_expr).rsplit("/", 1)[1]
        for m in messages_of(sample.payload.to_bytes()):
            seen[what].append(decode_control(m)[1])

    subs = [session.declare_subscriber(f"agentcomm/{run}/ctl/{w}", on)
            for w in ("progress", "failed")]
    return session, subs, seen


def test_the_proxy_can_be_restarted_within_a_run(procs, tmp_path) -> None:
    import json

    from deploy_helpers import reference

    from agentcomm.settings import ChannelSettings
    run, ep, common, env = _hand_run(procs, tmp_path, [
        "--task", "nav", "--method", "resilient", "--episodes", "4", "--concurrency", "2",
        "--json"])
    session, subs, seen = _watch(ep, run)
    try:
        deadline = time.monotonic() + 60
        while not any(any(s >= 3 for _, s in p.get("inflight", [])) for p in seen["progress"]):
            assert time.monotonic() < deadline and env.poll() is None, procs.logs()
            time.sleep(0.05)
        old = procs.procs["proxy"]
        os.kill(old.pid, signal.SIGKILL)
        old.wait(timeout=10)
        # The environment notices, fails the episodes in flight (ctl/failed) and waits: only
        # then may a new proxy come (one seen before the loss would hide it).  Generous bound.
        deadline = time.monotonic() + 60
        while not seen["failed"]:
            assert time.monotonic() < deadline and env.poll() is None, procs.logs()
            time.sleep(0.05)
        procs.start("proxy2", ["proxy", *common, "--loss", "0.2", "--record",
                               str(tmp_path / "b.mcap")])
        out = procs.communicate("env", 120)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    assert env.returncode == 0, procs.logs()
    # Every episode in flight was marked failed (episode, step, reason: ctl/failed) ...
    assert seen["failed"], "no ctl/failed message"
    assert all(f["reason"] and f["step"] >= 0 and f["task"] == "nav"
               for f in seen["failed"]), seen["failed"]
    # ... and ran again: the results are complete and equal the in-process run.
    doc = json.loads(out)
    assert doc["episodes"] == reference("nav", "resilient", ChannelSettings(loss=0.2), 4)
    for name in ["proxy2", "coordinator"] + [f"agent{a}" for a in range(4)]:
        assert procs.procs[name].wait(timeout=15) == 0, procs.log(name)


def test_without_a_new_proxy_the_run_stops_after_the_timeout(procs, tmp_path) -> None:
    run, ep, common, env = _hand_run(procs, tmp_path, [
        "--task", "nav", "--episodes", "50", "--concurrency", "2"], timeout="4")
    session, subs, seen = _watch(ep, run)
    try:
        deadline = time.monotonic() + 60
        while not any(p.get("done", 0) >= 1 for p in seen["progress"]):
            assert time.monotonic() < deadline and env.poll() is None, procs.logs()
            time.sleep(0.05)
        pid = procs.procs["proxy"].pid
        os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        env.wait(timeout=30)
        took = time.monotonic() - killed
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    assert env.returncode == 1
    text = " ".join(procs.log("env").split())
    assert f"proxy (pid {pid})" in text and "no proxy came back within 4 s" in text, text
    # The loss is noticed at once (the link closes) or at worst after the lease; then 4 s.
    assert took < 4 + LEASE_S + 5, took
    assert len(seen["failed"]) >= 1
