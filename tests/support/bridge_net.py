"""Processes of the bridge tests and benchmark: routers, zenoh-python apps, the bridge itself.

Every process is started here and stopped by :class:`Procs` (by its own pid) when the block
ends, so a failing test leaves nothing behind; every wait has a timeout that names what hung.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

APPS = str(Path(__file__).resolve().parent / "zenoh_apps.py")
READY_TIMEOUT = 30.0


def free_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_LEFT: dict[int, bytes] = {}  # bytes read past a line, per pipe fd


def _readline(stream, timeout: float) -> str:
    """One line of a child's (binary) pipe, or "" if none comes within ``timeout`` seconds;
    what was read past the line is kept for the next call and for :meth:`Procs.result`."""
    import select
    fd = stream.fileno()
    buf = _LEFT.pop(fd, b"")
    deadline = time.monotonic() + timeout
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            _LEFT[fd] = buf
            return ""
        chunk = os.read(fd, 65536)
        if not chunk:
            _LEFT[fd] = buf
            return ""
        buf += chunk
    line, rest = buf.split(b"\n", 1)
    _LEFT[fd] = rest
    return line.decode(errors="replace") + "\n"


class Procs:
    """Processes started by one test, all ended (by pid) on exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                with contextlib.suppress(OSError):
                    if p.stdin:
                        p.stdin.close()
                    p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)

    def start(self, args: list[str], ready: bool = True) -> subprocess.Popen:
        p = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE,
                             env={**os.environ, "COLUMNS": "200"})
        self.procs.append(p)
        if ready:
            self.wait_ready(p)
        return p

    def app(self, *args: str, ready: bool = True) -> subprocess.Popen:
        return self.start([sys.executable, APPS, *args], ready=ready)

    def router(self) -> str:
        return self.routers(1)[0]

    def routers(self, n: int) -> list[str]:
        """``n`` routers on free loopback ports, started together (start-up is slow on a
        loaded host), each ready when this returns."""
        ports = [free_port() for _ in range(n)]
        procs = [self.app("router", str(port), ready=False) for port in ports]
        for p in procs:
            self.wait_ready(p)
        return [f"tcp/127.0.0.1:{port}" for port in ports]

    @staticmethod
    def wait_ready(p: subprocess.Popen) -> None:
        line = _readline(p.stdout, READY_TIMEOUT)  # an app prints "ready" first
        if line.strip() != "ready":
            err = p.stderr.read().decode(errors="replace")[-2000:] if p.poll() is not None else ""
            raise AssertionError(f"{p.args[2:4]} did not start: {line!r} {err}")

    def bridge(self, *args: str, ready: bool = True) -> subprocess.Popen:
        """``agentcomm bridge ARGS --json``; ready once it logs ``bridge ready``."""
        p = self.start([sys.executable, "-m", "agentcomm.cli", "bridge", *args, "--json"],
                       ready=False)
        if ready:
            self.bridge_ready(p)
        return p

    @staticmethod
    def bridge_ready(p: subprocess.Popen) -> None:
        deadline = time.monotonic() + READY_TIMEOUT
        seen = []
        while time.monotonic() < deadline:
            line = _readline(p.stderr, max(0.0, deadline - time.monotonic()))
            if not line:
                break
            seen.append(line)
            if "bridge ready" in line:
                return
        raise AssertionError(f"bridge did not start: {''.join(seen)[-3000:]}")

    @staticmethod
    def result(p: subprocess.Popen, timeout: float = 60.0) -> dict:
        """The JSON document an app prints at its end."""
        fds = p.stdout.fileno(), p.stderr.fileno()
        try:
            out_b, err_b = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err_b = p.communicate(timeout=5)
            raise AssertionError(f"{p.args[2:4]} did not finish in {timeout} s: "
                                 f"{err_b.decode(errors='replace')[-2000:]}") from None
        out = (_LEFT.pop(fds[0], b"") + out_b).decode(errors="replace")
        err = (_LEFT.pop(fds[1], b"") + err_b).decode(errors="replace")
        lines = [ln for ln in out.splitlines() if ln.strip().startswith("{")]
        if p.returncode != 0 or not lines:
            raise AssertionError(f"{p.args[2:4]} failed ({p.returncode}): {err[-2000:]}")
        return json.loads(lines[-1])

    @staticmethod
    def stop_bridge(p: subprocess.Popen, timeout: float = 30.0) -> dict:
        p.send_signal(signal.SIGTERM)
        return Procs.result(p, timeout)
