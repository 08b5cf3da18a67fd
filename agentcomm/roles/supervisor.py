"""``agentcomm up``: every role as its own OS process, supervised from here.

The supervisor opens the hub session (a Zenoh router on a free loopback port, multicast
scouting off) unless given ``--connect``, starts the roles with ``subprocess`` (never fork
after a session is open), follows the run through ``ctl/progress`` and ``ctl/result``, and
stops every child when the run ends, fails, or is interrupted:

* a child that exits early, or a liveliness token that disappears, fails the run with a
  message naming the role, its pid, and the episode and step in flight;
* children run in their own process group, get SIGTERM, then SIGKILL after a grace period,
  and watch their parent's pid so that nothing outlives the supervisor.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import BenchResults, EpisodeRecord, summarize_records
from agentcomm.protocol.auth import RoleKeys, derive_role_keys, new_master, role_label, roster
from agentcomm.protocol.plan import needs_coordinator, plan_episodes
from agentcomm.protocol.text import printable
from agentcomm.transport.keys import ROLES
from agentcomm.transport.runtime import RoleConfig, RoleFailure, Runtime
from agentcomm.transport.security import ENV_VAR, role_config
from agentcomm.transport.session import SHM_ENV, Endpoints, endpoints, free_port
from agentcomm.wire import WireError, decode_control

GRACE_S = 3.0
#: Above this many agents `up` runs its roles without Zenoh shared memory (measured: at 16+
#: agents it costs memory and time; at 4 agents it helps).
SHM_MAX_AGENTS = 8
PACKAGES = {"env": "environment", "coordinator": "coordinator", "agent": "agents",
            "proxy": "channel_proxy"}


@dataclass
class Child:
    role: str
    ident: str
    proc: subprocess.Popen
    log_path: Path

    @property
    def label(self) -> str:
        return self.role if self.ident == self.role else f"{self.role} {self.ident}"

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(f"    {line}" for line in text[-lines:])


@dataclass
class UpOptions:
    settings: BenchSettings
    run: str
    roles: tuple[str, ...] = ROLES
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    concurrency: int = 1
    clock: str = "lockstep"
    timeout: float = 30.0
    given: tuple[str, ...] = ()
    record: str | None = None
    record_args: tuple[str, ...] = ()  # the proxy's recording flags (agentcomm.record.options)
    extra_env_args: list[str] = field(default_factory=list)
    insecure: bool = False        # --insecure: no run key, unauthenticated messages
    master: bytes | None = None   # the run's master key (--run-key); None: a fresh one


@dataclass
class UpOutcome:
    code: int
    message: str = ""
    results: BenchResults | None = None
    processes: list[dict[str, Any]] = field(default_factory=list)
    logdir: Path | None = None  # the roles' logs, kept only when the run failed


def _signal_name(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


class Supervisor:
    def __init__(self, opts: UpOptions, progress=None) -> None:
        self.opts = opts
        self.progress = progress
        self.children: list[Child] = []
        self.records: dict[int, EpisodeRecord] = {}
        self.inflight: list[list[int]] = []
        self.last_inflight: list[list[int]] = []  # the last non-empty report
        self.failed: list[list[int]] = []         # (episode, step) of failed attempts
        self.total = len(plan_episodes(opts.settings))
        self.finished: dict | None = None
        self.env_error: str | None = None
        self.plan: dict | None = None
        self.lost: list[str] = []
        self.rt: Runtime | None = None
        self.alive: dict[tuple[str, str], int] = {}
        self.last_heartbeat = time.monotonic()
        self.logdir = Path(tempfile.mkdtemp(prefix=f"agentcomm-{opts.run}-"))
        # issue 10: a fresh master key per run (unless given); children get only their own
        # pair keys, through an inherited pipe (never argv, the environment or a file).
        self.master = None if opts.insecure else (opts.master or new_master())
        self.peers = roster(max(opts.settings.n_agents, 1))

    def role_keys(self, role: str, ident: str) -> RoleKeys | None:
        if self.master is None:
            return None
        return derive_role_keys(self.master, role_label(role, ident), self.peers)

    def _key_pipe(self, role: str, ident: str) -> int:
        """A pipe's read end holding the role's key file (read once by the child)."""
        data = self.role_keys(role, ident).to_json().encode()
        r, w = os.pipe()
        try:
            os.write(w, data)  # < 64 KiB (the pipe buffer) even for 250 agents
        finally:
            os.close(w)
        return r

    # -- hub and children -------------------------------------------------------------------------
    def hub(self) -> tuple[Endpoints, list[str]]:
        """The supervisor's own endpoints, and the connect endpoints given to the children."""
        o = self.opts
        if o.connect:
            return endpoints(None, o.connect, mode="client"), list(o.connect)
        from agentcomm.transport.security import listens_tls
        proto = "tls" if listens_tls() else "tcp"  # a secured config: TLS only (issue 10)
        listen = list(o.listen) or [f"{proto}/127.0.0.1:{free_port()}"]
        kids = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]") for e in listen]
        return Endpoints(mode="router", listen=tuple(listen)), kids

    def spawn(self, connect: list[str]) -> None:
        o = self.opts
        common = ["--run", o.run, "--parent-pid", str(os.getpid()), "--timeout", str(o.timeout)]
        for e in connect:
            common += ["--connect", e]
        wanted: list[tuple[str, str, list[str]]] = []
        if "proxy" in o.roles:
            args = ["--record", o.record, *o.record_args] if o.record else []
            wanted.append(("proxy", "proxy", args))
        if "agent" in o.roles:
            wanted += [("agent", str(a), ["--id", str(a)]) for a in range(o.settings.n_agents)]
        if "coordinator" in o.roles and needs_coordinator(o.settings):
            wanted.append(("coordinator", "coordinator", []))
        if "env" in o.roles:
            plan = {"plan": o.settings.to_dict(), "concurrency": o.concurrency,
                    "clock": o.clock, "given": list(o.given)}
            wanted.append(("env", "env", ["--plan", json.dumps(plan), "--quiet"]
                           + o.extra_env_args))
        env = dict(os.environ)
        env.pop("AGENTCOMM_RUN_KEY", None)  # the children get theirs explicitly
        env.pop("AGENTCOMM_INSECURE", None)
        if o.settings.n_agents > SHM_MAX_AGENTS and SHM_ENV not in env:
            env[SHM_ENV] = "0"  # what broke first under load: one shm pool per publisher
        for role, ident, args in wanted:
            log_path = self.logdir / f"{role}-{ident}.log"
            fds: tuple[int, ...] = ()
            if self.master is None:
                auth = ["--insecure"]
            else:
                fds = (self._key_pipe(role, ident),)
                auth = ["--run-key", f"/dev/fd/{fds[0]}"]
            child_env = env
            own = role_config(role_label(role, ident))
            if own is not None:  # security init: each child its own certificate and user
                child_env = {**env, ENV_VAR: str(own)}
            try:
                with open(log_path, "wb") as fh:
                    proc = subprocess.Popen(
                        [sys.executable, "-m", PACKAGES[role], *args, *common, *auth],
                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=fh,
                        start_new_session=True, env=child_env, pass_fds=fds)
            finally:
                for fd in fds:
                    os.close(fd)
            self.children.append(Child(role, ident, proc, log_path))

    def stop_children(self, natural: float = 0.0) -> None:
        """Stop every child: wait up to ``natural`` s for them to exit by themselves (after a
        finished run they have been told to stop), then SIGTERM, then SIGKILL."""
        deadline = time.monotonic() + natural
        for c in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        for c in self.children:
            if c.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.send_signal(signal.SIGCONT)  # a frozen child handles SIGTERM too
                    c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        for c in self.children:
            left = max(0.0, deadline - time.monotonic())
            try:
                c.proc.wait(timeout=left)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.kill()
                c.proc.wait(timeout=GRACE_S)

    # -- messages ---------------------------------------------------------------------------------
    def on_ctl(self, key: str, payload: bytes) -> None:
        what = key.rsplit("/", 1)[-1]
        try:
            header, body = decode_control(payload)
        except WireError:
            return
        self.last_heartbeat = time.monotonic()
        if what == "result":
            rec = EpisodeRecord(**{k: (float("nan") if v is None and k == "severity" else v)
                                   for k, v in body["record"].items()})
            self.records[header.episode] = rec
            if self.progress:
                self.progress(len(self.records), self.total)
        elif what == "progress":
            self.inflight = body.get("inflight", [])
            if self.inflight:
                self.last_inflight = self.inflight
            self.total = body.get("total", self.total) or self.total
        elif what == "failed":  # an attempt the environment gave up (agentcomm.roles.faults)
            self.failed.append([header.episode, body.get("step", 0)])
        elif what == "error":  # network text: escaped and attributed (issue 10)
            self.env_error = ("the environment reported: "
                              + printable(body.get("message", "unknown error")))
        elif what == "finished":
            self.finished = body
        elif what == "plan":
            self.plan = body.get("settings")

    def on_alive(self, key: str, _payload: bytes, deleted: bool) -> None:
        parts = key.split("/alive/", 1)[-1].split("/")
        if len(parts) != 4:
            return
        role, ident, pid, _token = parts
        if role == "up":
            return
        if not pid.isdigit() or int(pid) not in {c.proc.pid for c in self.children}:
            # Not one of ours: the environment judges the roles started elsewhere.
            if deleted and self.rt is not None:
                self.rt.reject(f"{key}: liveliness token of no child of this up went away "
                               "(ignored)")
            return
        if deleted:
            if self.finished is None and self.rt is not None:
                # issue 10: anyone on the network can withdraw a token it declared itself;
                # a role is lost only when it no longer answers with a signed hello.
                self.rt._tasks.append(self.rt.loop.create_task(
                    self._confirm_lost(role, ident, pid)))
        else:
            self.alive[(role, ident)] = int(pid)

    async def _confirm_lost(self, role: str, ident: str, pid: str) -> None:
        rt = self.rt
        try:
            answers = await rt.hellos(1.5, rt.keys.config(role, ident))
        except Exception:  # noqa: BLE001 - the session is closing: the run is ending anyway
            return
        label = role if ident == role else f"{role} {ident}"
        if answers:
            rt.reject(f"liveliness token {role}/{ident}/{pid} withdrawn while {label} answers "
                      "its signed hello: not its token, or a forged withdrawal (ignored)")
            return
        self.alive.pop((role, ident), None)
        if self.finished is None:
            self.lost.append(f"{label} (pid {printable(pid, 20)}) lost its liveliness token")

    def where(self) -> str:
        inflight = self.failed or self.inflight or self.last_inflight
        if inflight:
            ep, step = inflight[0]
            more = len(inflight) - 1
            return (f"during episode {ep} at step {step}"
                    + (f" ({more} more in flight)" if more else ""))
        return f"after {len(self.records)} of {self.total} episodes"

    # -- the run ----------------------------------------------------------------------------------
    async def supervise(self, rt: Runtime) -> UpOutcome:
        env_local = any(c.role == "env" for c in self.children)
        while True:
            await asyncio.sleep(0.05)
            if rt.stop.is_set():
                why = getattr(rt, "interrupted", None) or str(rt.error or "stopped")
                code = 128 + signal.Signals[why] if why in ("SIGINT", "SIGTERM") else 1
                return UpOutcome(code, f"interrupted ({why}) {self.where()}")
            if self.finished is not None:
                env = next((c for c in self.children if c.role == "env"), None)
                if env is None or env.proc.poll() is not None or \
                        len(self.records) >= self.finished.get("episodes", 0):
                    return self._success()
            for c in self.children:
                code = c.proc.poll()
                if code is None or (c.role == "env" and code == 0 and self.finished):
                    continue
                if c.role != "env" and self.finished is not None:
                    continue
                if c.role == "env" and self.finished is None and await self._a_child_failed():
                    # the env ended because another role failed: that role's error says why
                    c = next(k for k in self.children
                             if k.role != "env" and k.proc.poll() not in (None, 0))
                    code = c.proc.poll()
                # Give the environment a moment to report where the run stood.
                env = next((k for k in self.children if k.role == "env"), None)
                deadline = time.monotonic() + 2.0
                while self.env_error is None and not self.failed and \
                        time.monotonic() < deadline and \
                        c is not env and env is not None and env.proc.poll() is None:
                    await asyncio.sleep(0.05)
                # The environment's account (episode and step in flight) is the exact one.
                detail = f": {self.env_error}" if self.env_error else f" {self.where()}"
                tail = c.tail()
                return UpOutcome(1, f"{c.label} (pid {c.proc.pid}) {_signal_name(code)}"
                                    f"{detail}"
                                    + (f"\n  last lines of its log ({c.log_path}):\n{tail}"
                                       if tail else ""))
            if self.env_error is not None:
                await asyncio.sleep(0.2)
                if self.finished is None and await self._a_child_failed():
                    continue
                return UpOutcome(1, self.env_error)
            if self.lost:
                await asyncio.sleep(0.3)
                if self.finished is None and await self._a_child_failed():
                    continue
                return UpOutcome(1, f"{self.lost[0]} {self.where()}"
                                 + (f"; {self.env_error}" if self.env_error else ""))
            silent = time.monotonic() - self.last_heartbeat
            limit = self.opts.timeout + 10.0
            if silent > limit:
                who = "the environment" + ("" if env_local else " (not started here)")
                return UpOutcome(1, f"no word from {who} for {silent:.0f} s {self.where()}: "
                                    "is it running on this --run and endpoint?")

    async def _a_child_failed(self, wait: float = 2.0) -> bool:
        """Whether a role other than the env exits with an error within ``wait`` s: a role
        that fails (a user method that raised) drops its token just before it exits, and its
        own error, at the end of its log, says more than "liveliness lost"."""
        erring = [c for c in self.children if c.role != "env" and "] error: " in c.tail(60)]
        deadline = time.monotonic() + wait  # only those that said "error:" are waited for
        while erring:
            if any(c.proc.poll() not in (None, 0) for c in erring):
                return True
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.05)
        return False

    def _success(self) -> UpOutcome:
        settings = BenchSettings.from_dict(self.plan) if self.plan else self.opts.settings
        records = [self.records[k] for k in sorted(self.records)]
        seconds = float(self.finished.get("seconds", 0.0)) if self.finished else 0.0
        return UpOutcome(0, "", BenchResults(settings, records, summarize_records(records),
                                             seconds))

    def processes(self) -> list[dict[str, Any]]:
        return [{"role": c.role, "id": c.ident, "pid": c.proc.pid} for c in self.children]


async def _up(sup: Supervisor) -> UpOutcome:
    own, kids = sup.hub()
    config = RoleConfig(role="up", ident="up", run=sup.opts.run, endpoints=own,
                        timeout=sup.opts.timeout, auth=sup.role_keys("up", "up"))
    async with Runtime(config) as rt:
        sup.rt = rt
        for what in ("result", "progress", "error", "finished", "plan", "failed"):
            rt.subscribe(rt.keys.ctl(what), sup.on_ctl)
        rt.subscribe_liveliness(rt.keys.alive_all, sup.on_alive)
        try:
            sup.spawn(kids)
            outcome = await sup.supervise(rt)
        except RoleFailure as exc:
            outcome = UpOutcome(1, str(exc))
        finally:
            sup.stop_children(natural=GRACE_S if sup.finished is not None else 0.0)
    outcome.processes = sup.processes()
    return outcome


def run_up(opts: UpOptions, progress=None) -> UpOutcome:
    """Run ``up``; its log directory is removed after a successful run and kept (named in
    ``UpOutcome.logdir``) after a failure, so nothing is left behind that nobody needs."""
    sup = Supervisor(opts, progress)
    try:
        outcome = asyncio.run(_up(sup))
    except KeyboardInterrupt:  # SIGINT before the runtime's own handler was installed
        outcome = UpOutcome(130, f"interrupted (SIGINT) {sup.where()}")
    finally:
        sup.stop_children()
    if outcome.code == 0:
        shutil.rmtree(sup.logdir, ignore_errors=True)
    else:
        outcome.logdir = sup.logdir
    return outcome
