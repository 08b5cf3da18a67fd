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
                             stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "COLUMNS": "200"})
        self.procs.append(p)
        if ready:
            deadline = time.monotonic() + READY_TIMEOUT
            line = p.stdout.readline()  # the app prints "ready" first
            if line.strip() != "ready" or time.monotonic() > deadline:
                raise AssertionError(f"{args[2:4]} did not start: {line!r} "
                                     f"{p.stderr.read()[-2000:] if p.poll() is not None else ''}")
        return p

    def app(self, *args: str, ready: bool = True) -> subprocess.Popen:
        return self.start([sys.executable, APPS, *args], ready=ready)

    def router(self) -> str:
        port = free_port()
        self.app("router", str(port))
        return f"tcp/127.0.0.1:{port}"

    def bridge(self, *args: str) -> subprocess.Popen:
        """``agentcomm bridge ARGS --json``; ready once it logs ``bridge ready``."""
        p = self.start([sys.executable, "-m", "agentcomm.cli", "bridge", *args, "--json"],
                       ready=False)
        deadline = time.monotonic() + READY_TIMEOUT
        seen = []
        while time.monotonic() < deadline:
            line = p.stderr.readline()
            if not line:
                break
            seen.append(line)
            if "bridge ready" in line:
                return p
        raise AssertionError(f"bridge did not start: {''.join(seen)[-3000:]}")

    @staticmethod
    def result(p: subprocess.Popen, timeout: float = 60.0) -> dict:
        """The JSON document an app prints at its end."""
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate(timeout=5)
            raise AssertionError(f"{p.args[2:4]} did not finish in {timeout} s: {err[-2000:]}"
                                 ) from None
        lines = [ln for ln in out.splitlines() if ln.strip().startswith("{")]
        if p.returncode != 0 or not lines:
            raise AssertionError(f"{p.args[2:4]} failed ({p.returncode}): {err[-2000:]}")
        return json.loads(lines[-1])

    @staticmethod
    def stop_bridge(p: subprocess.Popen, timeout: float = 30.0) -> dict:
        p.send_signal(signal.SIGTERM)
        return Procs.result(p, timeout)
