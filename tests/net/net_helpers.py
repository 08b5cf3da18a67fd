"""Helpers of the networked tests: run ``agentcomm up`` and check that nothing is left."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROLE_MODULES = ("environment", "coordinator", "agents", "channel_proxy")


TAG = "AGENTCOMM_TEST_TAG"


def _tag_of(p: Path) -> str | None:
    try:
        env = (p / "environ").read_bytes().split(b"\0")
    except OSError:
        return None
    prefix = f"{TAG}=".encode()
    for item in env:
        if item.startswith(prefix):
            return item[len(prefix):].decode(errors="replace")
    return None


def role_processes(tag: str | None = None) -> list[tuple[int, str]]:
    """(pid, cmdline) of every live role process (only those started under test tag ``tag``
    when given: other people's runs on this machine are not ours to judge)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in cmd if a]
        if len(args) >= 3 and args[1] == "-m" and args[2] in ROLE_MODULES:
            try:
                state = (p / "stat").read_text().split()[2]
            except OSError:
                continue
            if state != "Z" and (tag is None or _tag_of(p) == tag):
                out.append((int(p.name), " ".join(args)))
    return out


def role_children(parent: int) -> list[tuple[int, str, list[str]]]:
    """(pid, name, argv) of the role processes started by ``parent`` under this test's tag;
    name as ``up`` names them: 'agent 2', 'proxy', 'env', 'coordinator'."""
    out = []
    for child, cmd in role_processes(os.environ.get(TAG)):
        try:
            ppid = int(Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid != parent:
            continue
        args = cmd.split()
        module = args[2]
        if module == "agents":
            name = f"agent {args[args.index('--id') + 1]}"
        else:
            name = {"environment": "env", "channel_proxy": "proxy"}.get(module, module)
        out.append((child, name, args))
    return out


@contextlib.contextmanager
def killed_on_exit(proc: subprocess.Popen):
    """``proc`` for the block; killed and reaped after it if still running (a test that
    failed half-way must not leave an ``up`` behind)."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def client_session(endpoint: str, proc: subprocess.Popen | None = None,
                   seconds: float = 90.0):
    """A Zenoh client session on ``endpoint`` (the router of an ``up`` started by the test),
    retried until it opens: a loaded host can take many seconds to start the router.  The
    bound is generous (only reached when the router never comes); a ``proc`` that exits ends
    the wait at once."""
    import time

    from agentcomm.transport.session import NetError, endpoints, open_session
    deadline = time.monotonic() + seconds
    while True:
        try:
            return open_session(endpoints(None, [endpoint], mode="client"))
        except NetError:
            if time.monotonic() > deadline or (proc is not None and proc.poll() is not None):
                raise
            time.sleep(0.2)


def agentcomm_up(*args: str, timeout: float = 240.0, check: bool = True):
    """``agentcomm up ARGS --json`` as a subprocess; returns (returncode, document or None,
    stderr)."""
    cmd = [sys.executable, "-m", "agentcomm.cli", "up", *args, "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "COLUMNS": "200"})
    doc = json.loads(proc.stdout) if proc.returncode == 0 and proc.stdout.strip() else None
    if check and proc.returncode != 0:
        raise AssertionError(f"agentcomm up {' '.join(args)} failed ({proc.returncode}):\n"
                             f"{proc.stderr[-3000:]}")
    return proc.returncode, doc, proc.stderr


@pytest.fixture
def no_orphans(monkeypatch):
    """Fails the test if it leaves role processes behind (and cleans them up).  Every process
    the test starts inherits a unique environment tag, so only those are counted."""
    import time
    import uuid
    tag = uuid.uuid4().hex
    monkeypatch.setenv(TAG, tag)
    yield
    deadline = time.monotonic() + 5
    left = []
    while time.monotonic() < deadline:
        left = role_processes(tag)
        if not left:
            break
        time.sleep(0.1)
    for pid, _ in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, 9)
    assert not left, f"role processes left behind: {left}"
