"""``agentcomm up``: every role as its own OS process, supervised from here.

The supervisor opens the hub session (a Zenoh router on a free loopback port, multicast
scouting off) unless given ``--connect``, starts the roles with ``subprocess`` (never fork
after a session is open), follows the run through ``ctl/progress`` and ``ctl/result``, and
stops every child when the run ends, fails, or is interrupted:

* a child that exits early, or a liveliness token that disappears, fails the run with a
  message naming the role, its pid, and the episode and step in flight, once the
  environment's account of the run is in (agentcomm.protocol.watch: the exits of a finished
  run often arrive before its ``ctl/finished``);
* children run in their own process group, get SIGTERM, then SIGKILL after a grace period,
  and watch their parent's pid so that nothing outlives the supervisor.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import BenchResults, EpisodeRecord, summarize_records
from agentcomm.paths import private_dir
from agentcomm.protocol.auth import (
    OPERATOR,
    RoleKeys,
    derive_role_keys,
    new_master,
    role_label,
    roster,
)
from agentcomm.protocol.clock import WallClock
from agentcomm.protocol.live import control_file_text
from agentcomm.protocol.plan import Shard, needs_coordinator, plan_episodes, report
from agentcomm.protocol.text import printable
from agentcomm.protocol.watch import ChildExit, RunWatch
from agentcomm.transport.keys import ROLES
from agentcomm.transport.runtime import RoleConfig, RoleFailure, Runtime, enable_stack_dumps, log
from agentcomm.transport.security import ENV_VAR, role_config
from agentcomm.transport.session import Endpoints, endpoints, free_port, lease_ms
from agentcomm.wire import RejectKind, WireError, decode_control

GRACE_S = 3.0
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
    control_file: str | None = None  # where agentcomm ctl finds the run (issue 13)
    shards: int = 1               # up --shards K: K whole pipelines, run_up merges them
    shard: Shard = Shard()        # the part of the plan this supervisor's pipeline runs


@dataclass
class UpOutcome:
    code: int
    message: str = ""
    results: BenchResults | None = None
    processes: list[dict[str, Any]] = field(default_factory=list)
    logdir: Path | None = None  # the roles' logs, kept only when the run failed


class Supervisor:
    def __init__(self, opts: UpOptions, progress=None, logdir: Path | None = None) -> None:
        self.opts = opts
        self.progress = progress
        self.children: list[Child] = []
        self.records: dict[int, EpisodeRecord] = {}
        self.watch = RunWatch(WallClock(), len(opts.shard.of(plan_episodes(opts.settings))),
                              opts.timeout)
        self.plan: dict | None = None
        self._beats: dict[Any, int] = {}  # environment pid -> its last heartbeat (_news)
        self._had: set[bytes] = set()  # digests of the other ctl messages had (_news)
        self.rt: Runtime | None = None
        self.alive: dict[tuple[str, str], int] = {}
        self.logdir = logdir or Path(tempfile.mkdtemp(prefix=f"agentcomm-{opts.run}-"))
        # issue 10: a fresh master key per run (unless given); children get only their own
        # pair keys, through an inherited pipe (never argv, the environment or a file).
        self.master = None if opts.insecure else (opts.master or new_master())
        self.peers = roster(max(opts.settings.n_agents, 1))

    def role_keys(self, role: str, ident: str) -> RoleKeys | None:
        if self.master is None:
            return None
        return derive_role_keys(self.master, role_label(role, ident), self.peers)

    def write_control_file(self, connect: list[str]) -> None:
        """The file ``agentcomm ctl --run RUN`` reads (mode 0600): where to connect and the
        operator's key (agentcomm.protocol.live).  Live control is an extra: a file that
        cannot be written is a warning, not a failed run."""
        path = self.opts.control_file
        if path is None or "proxy" not in self.opts.roles:
            return
        key = None if self.master is None else derive_role_keys(
            self.master, OPERATOR, self.peers).to_json()
        text = control_file_text(self.opts.run, connect, key)
        try:
            for attempt in (1, 2):  # another run may remove the directory when it empties it
                private_dir(Path(path).parent)
                try:
                    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
                    break
                except FileNotFoundError:
                    if attempt == 2:
                        raise
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.chmod(path, 0o600)
            self.control_written = path
        except OSError as exc:
            log("up", f"cannot write {path} ({exc.strerror or exc}): agentcomm ctl needs "
                      "--connect and --run-key for this run", logging.WARNING)

    def remove_control_file(self) -> None:
        path = getattr(self, "control_written", None)
        if path is not None:
            with contextlib.suppress(OSError):
                os.unlink(path)
            with contextlib.suppress(OSError):  # the directory too, once no run uses it
                os.rmdir(Path(path).parent)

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
                    "clock": o.clock, "given": list(o.given),
                    "shard": [o.shard.index, o.shard.count]}
            wanted.append(("env", "env", ["--plan", json.dumps(plan), "--quiet"]
                           + o.extra_env_args))
        env = dict(os.environ)
        env.pop("AGENTCOMM_RUN_KEY", None)  # the children get theirs explicitly
        env.pop("AGENTCOMM_INSECURE", None)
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
        if not self._news(what, header.episode, body, payload):
            return
        w = self.watch
        w.heard()
        if what == "result":
            rec = EpisodeRecord(**{k: (float("nan") if v is None and k == "severity" else v)
                                   for k, v in body["record"].items()})
            self.records[header.episode] = rec
            w.on_result(len(self.records))
            if self.progress:
                self.progress(len(self.records), w.total)
        elif what == "progress":
            w.on_progress(body.get("inflight", []), body.get("total"))
        elif what == "failed":  # an attempt the environment gave up (agentcomm.roles.faults)
            w.on_failed(header.episode, body.get("step", 0))
        elif what == "error":  # network text: escaped and attributed (issue 10)
            w.on_error("the environment reported: "
                       + printable(body.get("message", "unknown error")))
        elif what == "finished":
            w.on_finished(body)
        elif what == "plan":
            self.plan = body.get("settings")

    def _news(self, what: str, episode: int, body: dict, payload: bytes) -> bool:
        """Whether a checked ``ctl`` message is one up has not had.  Anyone on the network
        can republish the environment's messages verbatim (their tags stay valid), and a
        replayed message must neither count as a sign of life (it would keep a dead or
        stuck run from ever being called so) nor undo what came after it: a heartbeat is
        news only with a higher ``beat``, a result only for an episode not yet in, anything
        else only the first time its bytes arrive."""
        if what == "progress":  # beats count from 1 in each environment process
            beat, pid = body.get("beat"), body.get("pid")
            if type(beat) is not int or beat <= self._beats.get(pid, 0):
                return False
            self._beats[pid] = beat
            return True
        if what == "result":
            return episode not in self.records
        digest = hashlib.blake2b(payload, digest_size=16).digest()
        if digest in self._had:
            return False
        self._had.add(digest)
        return True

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
                               "(ignored)", RejectKind.FAKE_TOKEN)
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
            answers = await rt.hellos(lease_ms() / 1000.0, rt.keys.config(role, ident))
        except Exception:  # noqa: BLE001 - the session is closing: the run is ending anyway
            return
        label = role if ident == role else f"{role} {ident}"
        if answers:
            rt.reject(f"liveliness token {role}/{ident}/{pid} withdrawn while {label} answers "
                      "its signed hello: not its token, or a forged withdrawal (ignored)",
                      RejectKind.FAKE_TOKEN)
            return
        self.alive.pop((role, ident), None)
        self.watch.on_lost(label, printable(pid, 20))

    @property
    def finished(self) -> dict | None:
        return self.watch.finished

    # -- the run ----------------------------------------------------------------------------------
    async def supervise(self, rt: Runtime) -> UpOutcome:
        """Poll the children and judge the run (agentcomm.protocol.watch) until it ends."""
        env = next((c for c in self.children if c.role == "env"), None)
        while True:
            await asyncio.sleep(0.05)
            if rt.stop.is_set():
                why = rt.interrupted or str(rt.error or "stopped")
                code = 128 + signal.Signals[why] if why in ("SIGINT", "SIGTERM") else 1
                return UpOutcome(code, f"interrupted ({why}) {self.watch.where()}")
            exits = [ChildExit(c.role, c.label, c.proc.pid, code) for c in self.children
                     if (code := c.proc.poll()) is not None]
            verdict = self.watch.judge(exits, env is not None,
                                       env.proc.poll() if env is not None else None)
            if verdict is None:
                continue
            if verdict.ok:
                return self._success()
            if (verdict.child is None or verdict.child.role == "env") and \
                    self.finished is None and await self._a_child_failed():
                continue  # the role that failed is named next time round, with its error
            message = verdict.message
            child = next((c for c in self.children if verdict.child is not None
                          and c.proc.pid == verdict.child.pid), None)
            tail = child.tail() if child is not None else ""
            if tail:
                message += f"\n  last lines of its log ({child.log_path}):\n{tail}"
            return UpOutcome(1, message)

    async def _a_child_failed(self, wait: float = 2.0) -> bool:
        """Whether a role other than the env exits with an error within ``wait`` s: a role
        that fails (a user method that raised) drops its token just before it exits, and its
        own error, at the end of its log, says more than "liveliness lost".  Judged by exit
        status only, never by the wording of a log; a role still running when the wait ends
        was not the cause (its lost token is reported as such)."""
        others = [c for c in self.children if c.role != "env"]
        deadline = time.monotonic() + wait
        while others:
            if any(c.proc.poll() not in (None, 0) for c in others):
                return True
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.05)
        return False

    def _success(self) -> UpOutcome:
        settings = BenchSettings.from_dict(self.plan) if self.plan else self.opts.settings
        records = report(settings, self.records)  # a silent method's under each condition
        seconds = float(self.finished.get("seconds", 0.0)) if self.finished else 0.0
        return UpOutcome(0, "", BenchResults(settings, records, summarize_records(records),
                                             seconds))

    def processes(self) -> list[dict[str, Any]]:
        return [{"role": c.role, "id": c.ident, "pid": c.proc.pid} for c in self.children]


async def _up(sup: Supervisor) -> UpOutcome:
    own, kids = sup.hub()
    sup.write_control_file(kids)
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
    enable_stack_dumps()
    if opts.shards > 1:
        return _run_shards(opts, progress)
    sup = Supervisor(opts, progress)
    try:
        outcome = asyncio.run(_up(sup))
    except KeyboardInterrupt:  # SIGINT before the runtime's own handler was installed
        outcome = UpOutcome(130, f"interrupted (SIGINT) {sup.watch.where()}")
    finally:
        sup.stop_children()
        sup.remove_control_file()
    if outcome.code == 0:
        shutil.rmtree(sup.logdir, ignore_errors=True)
    else:
        outcome.logdir = sup.logdir
    return outcome


# -- up --shards K ---------------------------------------------------------------------------------
# A lockstep step is a chain (environment -> agents -> proxy -> agents -> environment) in
# which the environment and the proxy are serial stages, so one pipeline keeps about 1.3 of
# this machine's 2 cores busy (docs/networked.md, Speed).  K pipelines that share nothing,
# each with its own hub, run key and roles, over every K-th planned episode, fill the cores;
# the episodes are the plan's, with the plan's ids and seeds, so the merged results are the
# ones a single pipeline gives (tests/net/test_net_shards.py).

def _shard_options(opts: UpOptions, index: int) -> UpOptions:
    return replace(opts, run=f"{opts.run}-{index}", shard=Shard(index, opts.shards),
                   control_file=None, shards=1)


async def _up_shards(sups: list[Supervisor]) -> UpOutcome:
    """Run the pipelines together; the first one that fails stops the others (a signal
    reaches only the runtime that installed its handler last, so the same path carries a
    Ctrl-C to every pipeline), and its outcome, named by shard, is the run's."""
    def stop_all(why: str) -> None:
        for i, s in enumerate(sups):
            if i not in outcomes and s.rt is not None and not s.rt.stop.is_set():
                s.rt.interrupted = s.rt.interrupted or why
                s.rt.stop.set()

    tasks = {asyncio.ensure_future(_up(s)): i for i, s in enumerate(sups)}
    outcomes: dict[int, UpOutcome] = {}
    failed: tuple[int, UpOutcome] | None = None
    pending = set(tasks)
    loop = asyncio.get_running_loop()
    while pending:
        done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
        # The handler installed last may be a finished pipeline's, whose stop nobody
        # awaits any more: from now on a signal stops every pipeline still running.
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not main thread
                loop.add_signal_handler(sig, stop_all, signal.Signals(sig).name)
        for t in done:
            i, outcome = tasks[t], t.result()
            outcomes[i] = outcome
            if outcome.code != 0 and failed is None:
                failed = (i, outcome)
                stop_all(f"shard {i} failed")
    if failed is not None:
        i, outcome = failed
        return UpOutcome(outcome.code, f"shard {i} of {len(sups)}: {outcome.message}",
                         processes=[p for j in sorted(outcomes) for p in outcomes[j].processes])
    settings = sups[0].opts.settings
    plans = [s.plan for s in sups if s.plan]
    if plans:
        settings = BenchSettings.from_dict(plans[0])
    records: dict[int, EpisodeRecord] = {}
    for s in sups:
        records.update(s.records)
    rows = report(settings, records)
    seconds = max(float((s.finished or {}).get("seconds", 0.0)) for s in sups)
    return UpOutcome(0, "", BenchResults(settings, rows, summarize_records(rows), seconds),
                     processes=[p for j in sorted(outcomes) for p in outcomes[j].processes])


def _run_shards(opts: UpOptions, progress=None) -> UpOutcome:
    logdir = Path(tempfile.mkdtemp(prefix=f"agentcomm-{opts.run}-"))
    done = [0] * opts.shards
    totals = [0] * opts.shards

    def counter(i: int):
        def update(n: int, total: int) -> None:
            done[i], totals[i] = n, total
            if progress is not None:
                progress(sum(done), sum(totals))
        return update

    sups = []
    for i in range(opts.shards):
        own = logdir / f"shard{i}"
        own.mkdir()
        sups.append(Supervisor(_shard_options(opts, i), counter(i), own))
        totals[i] = sups[-1].watch.total
    try:
        outcome = asyncio.run(_up_shards(sups))
    except KeyboardInterrupt:
        outcome = UpOutcome(130, "interrupted (SIGINT) "
                            + "; ".join(f"shard {i} {s.watch.where()}"
                                        for i, s in enumerate(sups)))
    finally:
        for s in sups:
            s.stop_children()
    if outcome.code == 0:
        shutil.rmtree(logdir, ignore_errors=True)
    else:
        outcome.logdir = logdir
    return outcome
