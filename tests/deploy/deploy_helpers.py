"""Helpers of the deployment tests: role processes started by hand, cleaned up whatever
happens, and the in-process reference results they must equal."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

ROLE_MODULES = ("environment", "coordinator", "agents", "channel_proxy")
AGENTCOMM = [sys.executable, "-m", "agentcomm.cli"]


def role_processes() -> list[tuple[int, str]]:
    """(pid, cmdline) of every live role process (``python -m <role>`` or ``agentcomm.cli``
    role commands) on this machine, zombies excluded."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            args = [a.decode(errors="replace")
                    for a in (p / "cmdline").read_bytes().split(b"\0") if a]
            state = (p / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state == "Z" or len(args) < 3 or args[1] != "-m":
            continue
        if args[2] in ROLE_MODULES or (args[2] == "agentcomm.cli" and len(args) > 3 and args[3]
                                       in ("up", "env", "coordinator", "agent", "proxy",
                                           "router")):
            out.append((int(p.name), " ".join(args)))
    return out


def of_runs(runs: set[str]) -> list[tuple[int, str]]:
    """Role processes of these run ids (other people's runs on this machine are not ours)."""
    out = []
    for pid, cmd in role_processes():
        args = cmd.split()
        if any(args[i] == "--run" and args[i + 1] in runs for i in range(len(args) - 1)):
            out.append((pid, cmd))
    return out


def wait_no_orphans(runs: set[str], seconds: float = 5.0) -> list[tuple[int, str]]:
    """Role processes of ``runs`` still alive after ``seconds`` (killed, and returned, so the
    caller can fail the test)."""
    deadline = time.monotonic() + seconds
    left: list[tuple[int, str]] = []
    while time.monotonic() < deadline:
        left = of_runs(runs)
        if not left:
            return []
        time.sleep(0.1)
    for pid, _ in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)
    return left


def drain(sub, limit: int = 4096) -> Iterator:
    """The samples a ring-buffer subscriber holds now, oldest first, at most ``limit`` (the
    hostile sessions read the run this way from their own thread: see attackers.py)."""
    for _ in range(limit):
        sample = sub.try_recv()
        if sample is None:
            return
        yield sample


class Procs:
    """Processes started by a test, each in its own session (process group), with its stderr
    in a log file; ``close()`` (also on errors) kills whatever is still running."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen] = {}
        self.runs: set[str] = set()
        # One master run key for the test's roles (issue 10: roles need --run-key or
        # --insecure); every role started here finds it through $AGENTCOMM_RUN_KEY.
        self.run_key = write_master_key(logdir / "run.key", agents=16)

    def run_id(self, name: str) -> str:
        """A fresh run id, remembered so that the fixture checks its processes are gone."""
        import secrets
        run = f"t{name}{secrets.token_hex(3)}"
        self.runs.add(run)
        return run

    def start(self, name: str, args: list[str], *, prefix: list[str] | None = None,
              stdout=subprocess.DEVNULL, env: dict | None = None) -> subprocess.Popen:
        log = open(self.logdir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the proc
        cmd = (prefix or []) + AGENTCOMM + list(args)
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=stdout, stderr=log,
                                start_new_session=True,
                                env={**os.environ, "COLUMNS": "1000",
                                     **({} if "--insecure" in args else
                                        {"AGENTCOMM_RUN_KEY": str(self.run_key)}),
                                     **(env or {})})
        proc._log = log  # type: ignore[attr-defined]
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def logs(self) -> str:
        return "\n".join(f"--- {n}:\n{self.log(n)[-1500:]}" for n in self.procs)

    def communicate(self, name: str, timeout: float) -> str:
        """The stdout of process ``name`` once it has exited; if it is still running after
        ``timeout`` s, an AssertionError that says where every process of the test's runs,
        and this one's threads, were waiting (their stacks and the ends of their logs)."""
        proc = self.procs[name]
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} still running after {timeout:g} s\n"
                                 + self.where_stuck()) from None
        return out.decode(errors="replace") if out else ""

    def where_stuck(self) -> str:
        """Stacks of the test's role processes (``kill -USR1``: agentcomm's stack dump),
        of this process's threads, and the ends of the logs: what a hung run leaves to
        read in CI, where nothing else of it is kept.  The processes are ended on the way."""
        import faulthandler
        import glob
        import tempfile
        for pid, _ in of_runs(self.runs):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGUSR1)
        # faulthandler writes a dump inside the SIGUSR1 handler, before a later SIGTERM is
        # handled: once every process of the runs is gone, every dump is in its log.
        self.close()
        wait_no_orphans(self.runs)
        with tempfile.TemporaryFile("w+") as fh:
            faulthandler.dump_traceback(fh, all_threads=True)
            fh.seek(0)
            ours = fh.read()
        logs = [(n, str(self.logdir / f"{n}.log")) for n in self.procs]
        for run in sorted(self.runs):  # up's children log under $TMPDIR/agentcomm-RUN-*/
            logs += [(Path(f).name, f) for f in sorted(glob.glob(
                os.path.join(tempfile.gettempdir(), f"agentcomm-{run}-*", "*.log")))]
        parts = [f"--- the test process's threads:\n{ours[-3000:]}"]
        for label, path in logs:
            with contextlib.suppress(OSError):
                parts.append(f"--- {label}:\n{Path(path).read_text(errors='replace')[-2500:]}")
        return "\n".join(parts)

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGCONT)
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 3
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
            with contextlib.suppress(Exception):
                p._log.close()  # type: ignore[attr-defined]
            if p.stdout is not None:
                p.stdout.close()

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_master_key(path: Path, agents: int) -> Path:
    """A run's master key file (what ``agentcomm security init`` writes as run.key)."""
    from agentcomm.protocol.auth import FILE_FORMAT, new_master
    path.write_text(json.dumps({"format": FILE_FORMAT, "master": new_master().hex(),
                                "agents": agents}))
    path.chmod(0o600)
    return path


def reference(task: str, method: str, channel: ChannelSettings | None = None,
              episodes: int = 2, seed: int = 42, n_agents: int = 4) -> list[dict]:
    """The per-episode rows ``agentcomm bench`` gives for these settings (JSON form)."""
    settings = BenchSettings(tasks=(task,), methods=(method,),
                             channel=channel or ChannelSettings(), episodes=episodes,
                             seed=seed, n_agents=n_agents)
    return json.loads(json.dumps(json_document(run_bench(settings))))["episodes"]


# --- docs/security.md examples ------------------------------------------------------------------

SECURITY_MD = Path(__file__).resolve().parents[2] / "docs" / "security.md"


def doc_files(md: Path = SECURITY_MD) -> dict[str, str]:
    """The code blocks of ``md`` whose first line is ``// file: NAME`` or ``# file: NAME``."""
    import re
    out = {}
    for m in re.finditer(r"```[a-z0-9]*\n(?://|#) file: (\S+)\n(.*?)```", md.read_text(),
                         re.S):
        out[m.group(1)] = m.group(2)
    return out


def write_doc_files(directory: Path, make_pki: bool = False) -> dict[str, Path]:
    """Write the examples of docs/security.md into ``directory`` (and run make-pki.sh)."""
    files = {}
    for name, text in doc_files().items():
        (directory / name).write_text(text)
        files[name] = directory / name
    if make_pki:
        r = subprocess.run(["bash", str(files["make-pki.sh"])], cwd=directory,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, f"make-pki.sh of docs/security.md failed:\n{r.stderr}"
    return files


def zenoh_client(endpoint: str, extra: dict | None = None, timeout_ms: int = 3000):
    """A raw Zenoh client session on ``endpoint`` (multicast off) with more config keys."""
    import zenoh
    c = zenoh.Config()
    for key, value in {"mode": "client", "connect/endpoints": [endpoint],
                       "listen/endpoints": [], "scouting/multicast/enabled": False,
                       "connect/timeout_ms": timeout_ms, "connect/exit_on_failure": True,
                       **(extra or {})}.items():
        c.insert_json5(key, json.dumps(value))
    return zenoh.open(c)


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, seconds: float = 60.0) -> None:
    import socket
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"nothing listens on 127.0.0.1:{port} after {seconds} s")


def messages_of(payload: bytes) -> list[bytes]:
    """The wire messages of a Zenoh payload: one plain message, or the messages of a frame
    (agentcomm/protocol/framing.py)."""
    try:
        from agentcomm.protocol.framing import is_frame, unpack_frame
    except ImportError:  # pragma: no cover - before frames existed
        return [payload]
    return unpack_frame(payload) if is_frame(payload) else [payload]
