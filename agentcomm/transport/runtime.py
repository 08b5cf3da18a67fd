"""What every role process shares: one Zenoh session, a liveliness token, a config queryable,
signal handling, an orphan watch, bounded waits, and an explicit close.

A role is used as ``async with Runtime(config) as rt: ...`` inside ``asyncio.run``; leaving the
block undeclares everything and closes the session, whatever happened.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from agentcomm.protocol.framing import is_frame, pack_frame, unpack_frame
from agentcomm.transport.bridge import Bridge
from agentcomm.transport.keys import Keys
from agentcomm.transport.session import (
    Endpoints,
    NetError,
    block_publisher,
    open_session,
    put_control,
)
from agentcomm.wire import RejectKind, WireError

DEFAULT_TIMEOUT = 30.0


class RoleFailure(RuntimeError):
    """A role must stop: the message says what happened and what to do."""


@dataclass
class RoleConfig:
    """What starts a role process (built from its command line)."""

    role: str                      # env | coordinator | agent | proxy | up
    ident: str                     # agent id, or the role name
    run: str
    endpoints: Endpoints = field(default_factory=Endpoints)
    claims: dict[str, Any] = field(default_factory=dict)  # options given to this role
    parent_pid: int | None = None  # exit when this process is gone (started by `up`)
    timeout: float = DEFAULT_TIMEOUT
    options: dict[str, Any] = field(default_factory=dict)  # role-specific extras

    @property
    def label(self) -> str:
        return self.role if self.ident == self.role else f"{self.role} {self.ident}"


#: The level of the roles' logs: debug, info (default), warning or error.
LOG_ENV = "AGENTCOMM_LOG"
#: Zenoh's own logs follow $RUST_LOG, errors only by default (zenoh-python's examples do so).
ZENOH_LOG_DEFAULT = "error"
_logger = logging.getLogger("agentcomm.roles")
_logging_ready = False


def setup_logging() -> None:
    """Role logs through :mod:`logging` on stderr as ``[role pid N] message``, at the level of
    $AGENTCOMM_LOG; Zenoh's own logs from $RUST_LOG.  Idempotent."""
    global _logging_ready
    if _logging_ready:
        return
    raw = os.environ.get(LOG_ENV, "info")
    level = logging.getLevelName(raw.upper())
    if not isinstance(level, int):
        raise NetError(f"${LOG_ENV}={raw!r}: use debug, info, warning or error")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("[%(role)s pid %(process)d] %(message)s"))
    _logger.addHandler(handler)
    _logger.setLevel(level)
    _logger.propagate = False
    with contextlib.suppress(Exception):  # already initialised in this process
        zenoh.init_log_from_env_or(ZENOH_LOG_DEFAULT)
    _logging_ready = True


def log(label: str, message: str, level: int = logging.INFO) -> None:
    """Log ``message`` of the role ``label`` (see :func:`setup_logging`)."""
    if not _logging_ready:
        setup_logging()
    _logger.log(level, message, extra={"role": label})


class Runtime:
    """The Zenoh session and lifecycle of one role."""

    def __init__(self, config: RoleConfig) -> None:
        self.config = config
        self.keys = Keys(config.run)
        self.session: zenoh.Session | None = None
        self.stop = asyncio.Event()
        self.error: BaseException | None = None
        self.interrupted: str | None = None  # the signal's name, once one stopped the role
        self._declared: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._tasks: list[asyncio.Task] = []
        self.bad_messages = 0
        self.frames = not os.environ.get("AGENTCOMM_NO_FRAMES")
        self._outbox: dict[str, list[bytes]] = {}
        self._flush_scheduled = False
        self._last_log = 0.0
        from agentcomm.protocol.hostile import RejectLedger
        self.rejections = RejectLedger()  # by kind; published on ctl/rejected/<role>/<id>

    # -- lifecycle ------------------------------------------------------------------------------
    async def __aenter__(self) -> Runtime:
        self.loop = asyncio.get_running_loop()
        # A role allocates many short-lived objects per message and keeps few: move what
        # start-up made out of the collector's way and collect the young generation rarely.
        gc.freeze()
        gc.set_threshold(50_000, 50, 100)
        setup_logging()
        self.session = open_session(self.config.endpoints)
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not main thread
                self.loop.add_signal_handler(sig, self._on_signal, sig)
        if self.config.parent_pid:
            self._tasks.append(self.loop.create_task(self._watch_parent()))
        self._tasks.append(self.loop.create_task(self._report_rejections()))
        claims = json.dumps({"role": self.config.role, "id": self.config.ident,
                             "pid": os.getpid(), **self.config.claims}).encode()
        q = self.session.declare_queryable(
            self.keys.config(self.config.role, self.config.ident),
            lambda query: query.reply(query.key_expr, claims))
        self._declared.append(q)
        if self.config.role != "up":  # the supervisor ends the run itself
            stop_bridge = Bridge(self.loop, self._on_stop)
            self._declared.append(stop_bridge.subscribe(self.session, self.keys.ctl("stop")))
        return self

    async def __aexit__(self, *exc: Any) -> None:
        if self.session is not None:
            self.flush()  # what was put last (results, stop) must still go out
        for t in self._tasks:
            t.cancel()
        if self.rejections.total and self.session is not None:
            with contextlib.suppress(Exception):  # the final counts, best effort
                self.publish_rejections(final=True)
                self.flush()  # now: the session closes before the loop would run it
        for d in reversed(self._declared):
            with contextlib.suppress(Exception):  # already gone with the session
                d.undeclare()
        self._declared.clear()
        self._publishers.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

    def announce(self) -> None:
        """Declare the liveliness token: call once every subscriber is declared, so whoever
        sees the token can rely on being heard."""
        c = self.config
        tok = self.session.liveliness().declare_token(self.keys.alive(c.role, c.ident,
                                                                      os.getpid()))
        self._declared.append(tok)

    def _on_stop(self, key: str, payload: bytes) -> None:
        from agentcomm.protocol.hostile import check_stop
        from agentcomm.protocol.lockstep import ProtocolError
        try:
            check_stop(payload)  # garbage on ctl/stop must not stop anyone
        except (WireError, ProtocolError) as exc:
            self.reject_error(f"{key}: bad stop", exc)
            return
        self.stop.set()

    def _on_signal(self, sig: int) -> None:
        self.interrupted = signal.Signals(sig).name
        self.stop.set()

    async def _watch_parent(self) -> None:
        pid = self.config.parent_pid
        while True:
            await asyncio.sleep(0.25)
            if os.getppid() != pid:
                self.fail(RoleFailure(f"parent process {pid} is gone; exiting"))
                return

    # -- messaging ------------------------------------------------------------------------------
    def subscribe(self, key: str, handler: Callable[[str, bytes], None]) -> Bridge:
        def unframe(k: str, payload: bytes) -> None:
            if not is_frame(payload):
                handler(k, payload)
                return
            try:
                messages = unpack_frame(payload)
            except WireError as exc:
                self.reject_error(k, exc)
                return
            for m in messages:
                handler(k, m)

        bridge = Bridge(self.loop, unframe, on_error=self.fail)
        self._declared.append(bridge.subscribe(self.session, key))
        return bridge

    def subscribe_liveliness(self, key: str, handler: Callable[[str, bytes, bool], None]):
        bridge = Bridge(self.loop, handler, on_error=self.fail)
        self._declared.append(bridge.subscribe_liveliness(self.session, key))
        return bridge

    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key``; messages for one key within one loop iteration go
        out together as one frame (agentcomm/protocol/framing.py) unless frames are off."""
        if not self.frames:
            self._put_now(key, payload)
            return
        box = self._outbox.get(key)
        if box is None:
            self._outbox[key] = [payload]
        else:
            box.append(payload)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            self.loop.call_soon(self.flush)

    def flush(self) -> None:
        self._flush_scheduled = False
        box, self._outbox = self._outbox, {}
        for key, msgs in box.items():
            self._put_now(key, msgs[0] if len(msgs) == 1 else pack_frame(msgs))

    def _put_now(self, key: str, payload: bytes) -> None:
        if self.session is None:
            return
        if "/ctl/" in key:
            # Control messages are few: no declared publisher, hence no writer-side filtering
            # (agentcomm.transport.session.put_control says why).
            put_control(self.session, key, payload)
            return
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = block_publisher(self.session, key)
            self._declared.append(pub)
        pub.put(payload)

    def query_configs(self, timeout: float) -> list[dict[str, Any]]:
        """Every role's claims (the config queryables of this run)."""
        out = []
        # Every role's queryable must answer: the default target (BEST_MATCHING) asks one.
        replies = self.session.get(self.keys.config_all(), target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE,
                                   timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                try:
                    out.append(json.loads(reply.ok.payload.to_bytes()))
                except ValueError:
                    self.reject("config reply is not JSON", RejectKind.BAD_BODY)
        return out

    # -- errors ---------------------------------------------------------------------------------
    def fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
        self.stop.set()

    def reject(self, why: str, kind: RejectKind) -> None:
        """Count by kind and log (rate-limited) a malformed or unexpected message; never
        crash."""
        self.bad_messages += 1
        self.rejections.add(why, kind)
        now = time.monotonic()
        if now - self._last_log > 1.0:
            self._last_log = now
            log(self.config.label, f"rejected a message ({self.bad_messages} so far, "
                                   f"{kind.value}): {why}", logging.WARNING)

    def reject_error(self, context: str, exc: BaseException) -> None:
        """:meth:`reject` for the error that refused a message (its kind is the error's)."""
        from agentcomm.protocol.hostile import kind_of
        self.reject(f"{context}: {type(exc).__name__}: {exc}", kind_of(exc))

    def publish_rejections(self, final: bool = False) -> None:
        """Publish the rejection counts by kind on ``ctl/rejected/<role>/<id>`` (the proxy
        hands them to its recorder); ``final``: the last report, as the role exits."""
        from agentcomm.protocol.hostile import rejection_report
        c = self.config
        self.put(self.keys.ctl(f"rejected/{c.role}/{c.ident}"),
                 rejection_report(c.role, c.ident, os.getpid(), self.rejections, final))

    async def _report_rejections(self) -> None:
        while True:
            await asyncio.sleep(self.rejections.interval)
            if self.rejections.due() and self.session is not None:
                self.publish_rejections()

    async def wait(self, fut: asyncio.Future | asyncio.Event, timeout: float,
                   what: str | Callable[[], str]) -> Any:
        """Await ``fut`` for at most ``timeout`` s; a stop or an error ends the wait early."""
        stop = asyncio.ensure_future(self.stop.wait())
        target = asyncio.ensure_future(fut.wait() if isinstance(fut, asyncio.Event) else fut)
        try:
            done, _ = await asyncio.wait({stop, target}, timeout=timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if target in done:
            return target.result()
        if not isinstance(fut, asyncio.Future):
            target.cancel()
        what = what() if callable(what) else what
        if self.error is not None:
            raise self.error
        if self.stop.is_set():
            raise RoleFailure(f"stopped ({self.interrupted or 'stop requested'}) "
                              f"while waiting for {what}")
        raise RoleFailure(f"timed out after {timeout:g} s waiting for {what}")


def raise_net(exc: Exception) -> RoleFailure:
    return RoleFailure(str(exc)) if isinstance(exc, NetError) else RoleFailure(repr(exc))
