"""Live control through the processes (issue 13): ``agentcomm ctl --run RUN set`` changes the
proxy's channel while a run goes; the change is recorded where it took effect, and ``replay``
reproduces the run.  A set without the run's key is refused and counted.

The runs are lockstep (a replay of lockstep is exact; realtime replays are statistical,
tests/record/test_record_realtime.py).  To change the channel mid-run whatever the load, the
test freezes the environment (SIGSTOP) once the proxy reports an episode past its first
steps, which holds the run at a step boundary; the leases are long, so the freeze costs no
liveliness.  Every wait is on a condition with a generous bound.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from agentcomm.paths import control_file

pytestmark = [pytest.mark.net, pytest.mark.slow]

WAIT_S = 120.0


def _cli(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agentcomm.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=WAIT_S,
                          env={**os.environ, "COLUMNS": "200"})


def _start(cwd: Path, run: str, episodes: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "search", "--method", "full",
         "--episodes", str(episodes), "--concurrency", "2", "--timeout", str(WAIT_S),
         "--run", run, "--json"], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "COLUMNS": "200", "AGENTCOMM_LEASE_MS": "60000"})


def _until(what: str, cond, proc: subprocess.Popen):
    deadline = time.monotonic() + WAIT_S
    while True:
        got = cond()
        if got:
            return got
        if proc.poll() is not None:
            raise AssertionError(f"up ended while waiting for {what}:\n"
                                 f"{proc.stderr.read()[-3000:]}")
        assert time.monotonic() < deadline, f"no {what} after {WAIT_S} s"
        time.sleep(0.02)


def _env_pid(tag: str) -> int | None:
    from net_helpers import role_processes
    pids = [pid for pid, cmd in role_processes(tag) if " -m environment" in cmd]
    return pids[0] if pids else None


def _ask_state(ctl_file: Path) -> dict:
    """The proxy's state, asked in process (a ctl process per poll would be slow)."""
    import secrets

    from agentcomm.protocol.auth import OPERATOR, OPERATOR_NODE, RoleKeys
    from agentcomm.protocol.live import parse_control_file, request
    from agentcomm.protocol.lockstep import PROXY
    from agentcomm.transport.control import ask
    from agentcomm.transport.keys import Keys
    from agentcomm.transport.session import endpoints
    from agentcomm.wire import Kind, decode_control, encode_control
    run, connect, key = parse_control_file(ctl_file.read_text())
    keys = RoleKeys.from_json(key, want=OPERATOR)
    k = Keys(run).ctl("channel")
    msg = keys.seal(k, "ctl/channel", encode_control(
        Kind.CONTROL, sender=OPERATOR_NODE, receiver=PROXY, stamp=0, episode=0,
        body=request("get", secrets.token_hex(8))))
    answers = ask(endpoints(None, connect, mode="client"), k, msg, WAIT_S)
    assert answers and answers[0].payload is not None, answers
    keys.open(answers[0].key, "ctl/channel/reply", answers[0].payload)
    return decode_control(answers[0].payload)[1]


def _mid_way(ctl_file: Path) -> bool:
    """An episode is in flight at the proxy, past its first step."""
    return any(t > 0 for t in _ask_state(ctl_file)["steps"].values())


def _get(cwd: Path, run: str, *extra: str) -> dict:
    r = _cli(cwd, "ctl", "--run", run, "--timeout", "60", *extra, "get", "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _finish(proc: subprocess.Popen) -> dict:
    out, errs = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, errs[-3000:]
    return json.loads(out)


@contextlib.contextmanager
def _live_run(cwd: Path, episodes: int):
    """A recorded ``up`` run whose control file exists and whose environment is known:
    yields (run, up's process, the control file, the environment's pid).  On the way out
    the environment is resumed (a test may have frozen it) and an unfinished ``up`` killed."""
    tag = os.environ["AGENTCOMM_TEST_TAG"]
    run = "live" + uuid.uuid4().hex[:8]
    proc = _start(cwd, run, episodes=episodes)
    env_pid = None
    try:
        ctl_file = control_file(run)
        _until("the control file", ctl_file.is_file, proc)
        env_pid = _until("the environment", lambda: _env_pid(tag), proc)
        yield run, proc, ctl_file, env_pid
    finally:
        if env_pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(env_pid, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_set_mid_run_is_applied_recorded_and_replayed(tmp_path, no_orphans) -> None:
    with _live_run(tmp_path, episodes=8) as (run, proc, ctl_file, env_pid):
        assert ctl_file.stat().st_mode & 0o777 == 0o600  # it holds the operator's key
        while True:  # hold the run, whatever the load, with an episode past its first step
            _until("an episode in flight", lambda: _mid_way(ctl_file), proc)
            os.kill(env_pid, signal.SIGSTOP)
            if _mid_way(ctl_file):
                break
            os.kill(env_pid, signal.SIGCONT)  # frozen between episodes: again
        before = _get(tmp_path, run)
        assert before["overrides"] == {} and before["secured"] is True
        r = _cli(tmp_path, "ctl", "--run", run, "--timeout", "60", "set", "--loss", "1.0",
                 "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["overrides"] == {"loss": 1.0}
        after = _get(tmp_path, run)
        assert after["overrides"] == {"loss": 1.0} and after["channel"]["loss"] == 1.0
        assert [c["values"] for c in after["changes"]] == [{"loss": 1.0}]
        bad = _cli(tmp_path, "ctl", "--run", run, "--timeout", "60", "set", "--loss", "1.5")
        assert bad.returncode == 2 and "--loss" in bad.stderr and "range" in bad.stderr
        os.kill(env_pid, signal.SIGCONT)
        doc = _finish(proc)
    assert len(doc["episodes"]) == 8
    assert not ctl_file.exists()  # removed with the run

    from agentcomm.record.reader import Recording
    rec = Recording.load(tmp_path / "runs" / f"{run}.mcap")
    applied = {c["episode"]: c["step"] for c in rec.controls if c["episode"] >= 0}
    assert all(c["values"] == {"loss": 1.0} for c in rec.controls)
    # Taken mid-run: an episode in flight took it at a later step (episodes started later
    # have it from step 0; episodes over before it have none).
    assert any(s > 0 for s in applied.values()), applied
    kept = 0
    for eid, ep in rec.episodes.items():
        step = applied.get(eid)
        for tx in ep.tx:
            lost = tx["reason"] == "loss"
            assert lost == (step is not None and tx["step"] >= step), (eid, step, tx)
            kept += not lost
    assert kept > 0

    path = str(tmp_path / "runs" / f"{run}.mcap")
    from foxglove_check import check_file  # every record decodes under its schema

    from agentcomm.record import schemas as S
    assert check_file(path)[S.TOPIC_CONTROL] == len(rec.controls)
    r = _cli(tmp_path, "replay", path)
    assert r.returncode == 0, r.stderr
    assert "skipped" not in r.stderr, r.stderr
    from agentcomm.record.replay import replay
    result = replay(rec)
    assert not result.skipped and len(result.outcomes) == 8
    assert all(o.match for o in result.outcomes)


def test_a_set_without_the_runs_key_is_refused_and_counted(tmp_path, no_orphans) -> None:
    with _live_run(tmp_path, episodes=2) as (run, proc, ctl_file, env_pid):
        os.kill(env_pid, signal.SIGSTOP)  # the run waits for us
        endpoint = json.loads(ctl_file.read_text())["connect"][0]
        _get(tmp_path, run)  # the proxy answers (the refusals below are its own)
        r = _cli(tmp_path, "ctl", "--run", run, "--connect", endpoint, "--insecure",
                 "--timeout", "60", "set", "--loss", "1.0")
        assert r.returncode == 2 and "refused" in r.stderr and "unauthenticated" in r.stderr
        other = tmp_path / "other.key"  # signed with another run's key: a forgery
        other.write_text(json.dumps({"format": "agentcomm-run-key/2",
                                     "master": os.urandom(32).hex(), "agents": 4}))
        other.chmod(0o600)
        r = _cli(tmp_path, "ctl", "--run", run, "--connect", endpoint, "--run-key", str(other),
                 "--timeout", "60", "set", "--loss", "1.0")
        assert r.returncode == 2 and "bad tag" in r.stderr, r.stderr
        assert _get(tmp_path, run)["overrides"] == {}  # nothing changed
        os.kill(env_pid, signal.SIGCONT)
        _finish(proc)
    from agentcomm.record.reader import Recording
    from agentcomm.record.rejections import recorded_rejections
    path = tmp_path / "runs" / f"{run}.mcap"
    assert not Recording.load(path).controls
    proxy = recorded_rejections(path)["proxy proxy"]
    assert proxy["counts"].get("bad_tag", 0) >= 2, proxy


def test_no_run_answering_is_an_error_not_a_hang(tmp_path) -> None:
    from agentcomm.transport.session import free_port
    r = _cli(tmp_path, "ctl", "--run", "nobody", "--connect",
             f"tcp/127.0.0.1:{free_port()}", "--insecure", "--timeout", "1", "get")
    assert r.returncode in (1, 2) and "error:" in r.stderr and r.stderr[-1:] == "\n"
