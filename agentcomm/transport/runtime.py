"""What every role process shares: one Zenoh session, a liveliness token, a config queryable,
signal handling, an orphan watch, bounded waits, and an explicit close.

A role is used as ``async with Runtime(config) as rt: ...`` inside ``asyncio.run``; leaving the
block undeclares everything and closes the session, whatever happened.

With a run key (``config.auth``, :mod:`agentcomm.protocol.auth`) every message put is sealed
with its tags, and every message received is checked before any handler sees it: a missing,
wrong or misplaced tag is a rejection like any malformed message.  The liveliness token
carries a random token id that the role's signed claims (its *hello*, the ``ctl/config``
answer) announce; see :meth:`Runtime.hello`.
"""

from __future__ import annotations

import asyncio
import contextlib
import faulthandler
import gc
import logging
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from agentcomm.protocol.auth import AuthError, RoleKeys
from agentcomm.protocol.framing import for_receiver, is_frame, pack_frame, unpack_frame
from agentcomm.protocol.lockstep import ProtocolError
from agentcomm.protocol.text import printable
from agentcomm.transport.bridge import Bridge, Inbox
from agentcomm.transport.keys import Keys
from agentcomm.transport.session import (
    Endpoints,
    NetError,
    block_publisher,
    lease_ms,
    open_session,
    put_control,
)
from agentcomm.wire import AUTH_VERSION, Kind, RejectKind, WireError, decode_control

DEFAULT_TIMEOUT = 30.0
#: How a role hands its final rejection counts to the recorder: tries, and seconds each.
FINAL_TRIES = 3
FINAL_ACK_S = 1.0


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
    auth: RoleKeys | None = None   # this role's pair keys; None only with --insecure

    @property
    def label(self) -> str:
        return self.role if self.ident == self.role else f"{self.role} {self.ident}"


#: The level of the roles' logs: debug, info (default), warning or error.
LOG_ENV = "AGENTCOMM_LOG"
#: Zenoh's own logs follow $RUST_LOG (zenoh-python's examples' init_log_from_env_or); they go to
#: stdout, so they are off unless $RUST_LOG is set.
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
    # Zenoh's own logger writes to stdout, which carries `up --json`'s document and a role's
    # results: it is turned on only when the user asks for it with $RUST_LOG.
    if os.environ.get("RUST_LOG"):
        with contextlib.suppress(Exception):  # already initialised in this process
            zenoh.init_log_from_env_or(ZENOH_LOG_DEFAULT)
    _logging_ready = True


def enable_stack_dumps() -> None:
    """``kill -USR1 PID`` makes the process write every thread's Python stack to its stderr
    (a role's log under ``up``) and go on: how to see where a run that seems stuck waits,
    without stopping it.  The deploy tests send it before they give up on a run."""
    if not hasattr(signal, "SIGUSR1"):  # not on Windows
        return
    try:
        sys.stderr.fileno()  # faulthandler writes to the file descriptor itself
    except (AttributeError, ValueError, OSError):  # io.UnsupportedOperation is both
        return  # stderr captured in memory (an in-process CLI runner): nothing to dump to
    faulthandler.register(signal.SIGUSR1, all_threads=True)


def log(label: str, message: str, level: int = logging.INFO) -> None:
    """Log ``message`` of the role ``label`` (see :func:`setup_logging`); text from the
    network in it is escaped (issue 10)."""
    if not _logging_ready:
        setup_logging()
    # Text from the network in ``message`` is escaped (issue 10): it is data, not terminal codes.
    _logger.log(level, printable(message), extra={"role": label})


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
        self.inbox: Inbox | None = None  # one per process: order across keys (bridge.py)
        self._flush_scheduled = False
        self._last_log = 0.0
        from agentcomm.protocol.hostile import RejectLedger
        self.rejections = RejectLedger()  # by kind; published on ctl/rejected/<role>/<id>
        self.auth = config.auth
        self._base = self.keys.base + "/"
        self.token = secrets.token_hex(8)  # announced in the signed hello (the claims)
        self.env_watch: dict[str, Any] | None = None  # the environment a role serves
        self.plan_nonce: str | None = None  # the plan taken, announced in the hello
        self._env_alive_sub = None

    # -- lifecycle ------------------------------------------------------------------------------
    async def __aenter__(self) -> Runtime:
        self.loop = asyncio.get_running_loop()
        self.inbox = Inbox(self.loop)
        self.inbox.after_drain = self._flush_after_drain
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
        own = self.keys.config(self.config.role, self.config.ident)
        # Replies name the role's own key (the query's may be a wildcard): the hello's tags
        # are made for that key, and the receiver checks them against it.  Made per query:
        # it says which plan the role has taken (the environment waits for that).
        q = self.session.declare_queryable(own, lambda query: query.reply(own, self.hello()))
        self._declared.append(q)
        # The supervisor ends the run itself; the environment is the one that says stop.
        if self.config.role not in ("up", "env"):
            stop_bridge = Bridge(self.inbox, self._checked(self._on_stop))
            self._declared.append(stop_bridge.subscribe(self.session, self.keys.ctl("stop")))
        return self

    def hello(self) -> bytes:
        """This role's claims (what it was started with), its pid and the id of its
        liveliness token, as a CONTROL message on its ``ctl/config`` key, signed for the
        environment and the supervisor: the only proof of which token is this role's."""
        from agentcomm.protocol.hostile import node_of_role
        c = self.config
        body = {"role": c.role, "id": c.ident, "pid": os.getpid(), "token": self.token,
                "plan": self.plan_nonce,
                **c.claims}
        header_msg = encode_control_fast(node_of_role(c.role, c.ident), body)
        return self.seal(self.keys.config(c.role, c.ident), header_msg)

    # -- authentication -------------------------------------------------------------------------
    def seal(self, key: str, message: bytes) -> bytes:
        """``message`` with its tags (unchanged without a run key)."""
        if self.auth is None:
            return message
        return self.auth.seal(key, key[len(self._base):], message)

    def check_error(self, key: str, message: bytes,
                    suffix: str | None = None) -> WireError | None:
        """The error that refuses ``message`` on ``key`` before anyone reads it (None: take
        it): its tags with a run key; without one (--insecure), only that it has none.
        ``suffix``: the route its tags were made for, when that is not the key's own (an
        acknowledgement is tagged as ``<suffix of key>/ack``, not as the key asked)."""
        if self.auth is None:
            if len(message) > 2 and message[:2] == b"AC" and message[2] == AUTH_VERSION:
                return AuthError("bad tag: authenticated message (wire version 2) but this "
                                 "role runs --insecure, without a run key")
            return None
        if not key.startswith(self._base):
            return AuthError(f"bad tag: key {key} is not of run {self.keys.run}")
        try:
            self.auth.open(key, suffix or key[len(self._base):], message)
        except WireError as exc:  # AuthError included
            return exc
        return None

    def check(self, key: str, message: bytes) -> str | None:
        """Why ``message`` on ``key`` must be rejected (None: take it); see :meth:`check_error`."""
        refused = self.check_error(key, message)
        return None if refused is None else str(refused)

    def _accepted(self, k: str, payload: bytes) -> list[bytes]:
        """The wire messages of one sample (a frame unpacked) that check out; each refused
        one is counted and reported (:meth:`reject_error`)."""
        if is_frame(payload):
            try:
                messages = unpack_frame(payload)
            except WireError as exc:
                self.reject_error(k, exc)
                return []
        else:
            messages = [payload]
        taken = []
        for m in messages:
            refused = self.check_error(k, m)
            if refused is None:
                taken.append(m)
            else:
                self.reject_error(k, refused)
        return taken

    def _checked(self, handler: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
        def checked(k: str, payload: bytes) -> None:
            for m in self._accepted(k, payload):
                handler(k, m)
        return checked

    def _checked_frames(self, handler: Callable[[str, list[bytes]], None]
                        ) -> Callable[[str, bytes], None]:
        """As :meth:`_checked`, but the messages of one sample that check out go to
        ``handler(key, messages)`` together (none: no call)."""
        def checked(k: str, payload: bytes) -> None:
            taken = self._accepted(k, payload)
            if taken:
                handler(k, taken)
        return checked

    async def __aexit__(self, *exc: Any) -> None:
        if self.session is not None:
            self.flush()  # what was put last (results, stop) must still go out
        for t in self._tasks:
            t.cancel()
        if self.rejections.total and self.session is not None:
            try:  # the final counts; a role that could not hand them over says why
                await self._send_final_rejections()
            except Exception as exc:  # noqa: BLE001 - exiting anyway; the log keeps the cause
                log(self.config.label, f"final rejection counts not sent: "
                                       f"{type(exc).__name__}: {exc}", logging.WARNING)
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
        tok = self.session.liveliness().declare_token(
            self.keys.alive(c.role, c.ident, os.getpid(), self.token))
        self._declared.append(tok)

    def _on_stop(self, key: str, payload: bytes) -> None:
        from agentcomm.protocol.hostile import check_stop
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
    def subscribe(self, key: str, handler: Callable[[str, bytes], None],
                  remote_only: bool = False) -> Bridge:
        """Hand every message on ``key`` (frames unpacked) whose tags check out to
        ``handler(key, message)``; the others are rejected.  ``remote_only``: not the
        role's own puts (a role cannot check the tags of what it signed for others)."""
        bridge = Bridge(self.inbox, self._checked(handler), on_error=self.fail)
        self._declared.append(bridge.subscribe(self.session, key, remote_only))
        return bridge

    def subscribe_frames(self, key: str, handler: Callable[[str, list[bytes]], None]) -> Bridge:
        """As :meth:`subscribe`, with the checked messages of each sample handed on together
        (the proxy records a sample's messages as one record), and the sample's send time
        known while the handler runs (:meth:`sent_at`)."""
        bridge = Bridge(self.inbox, self._checked_frames(handler), on_error=self.fail,
                        stamped=True)
        self._declared.append(bridge.subscribe(self.session, key))
        return bridge

    def subscribe_addressed(self, shared: str, key: str, node: int,
                            handler: Callable[[str, bytes], None]) -> Bridge:
        """Hand the messages for ``node`` that arrive in samples on ``shared`` (put there
        with ``put(key, ..., via=shared)``) to ``handler(key, message)``, each checked as if
        it had come on ``key``: its tag must be one made for ``key`` and this role, so a
        sample on ``shared`` can bring nothing that ``key`` itself could not.  Messages whose
        header names another receiver are skipped unread (they are other roles' to check);
        anything whose header does not parse is checked, and so rejected."""
        bridge = Bridge(self.inbox, self._addressed(key, node, handler), on_error=self.fail)
        self._declared.append(bridge.subscribe(self.session, shared))
        return bridge

    def _addressed(self, key: str, node: int, handler: Callable[[str, bytes], None]
                   ) -> Callable[[str, bytes], None]:
        """The sample handler of :meth:`subscribe_addressed`."""
        def addressed(k: str, payload: bytes) -> None:
            if is_frame(payload):
                try:
                    messages = unpack_frame(payload, node)  # the others' are skipped unread
                except WireError as exc:
                    self.reject_error(k, exc)
                    return
            else:
                messages = [payload] if for_receiver(payload, node) else []
            for m in messages:
                refused = self.check_error(key, m)
                if refused is None:
                    handler(key, m)
                else:
                    self.reject_error(f"{key} (on {k})", refused)
        return addressed

    def answer(self, key: str, reply_suffix: Callable[[str], str],
               handler: Callable[[str, bytes], bytes]) -> None:
        """Answer Zenoh queries on ``key`` on the loop: ``handler(asked, message)`` gets the
        key asked and the query's payload once its tags check out, and returns the reply (a
        CONTROL message), sealed here for the asker as the suffix ``reply_suffix(asked
        suffix)`` names (agentcomm.protocol.auth.route).  The key asked is
        the query's own (``key`` may be a wildcard): its route says who may sign the query.
        A query that does not check out is rejected (counted by kind) and answered with an
        error reply saying why, so the asker does not wait for a timeout."""
        loop = self.loop

        def on_query(query: zenoh.Query) -> None:  # Zenoh's thread: hand it to the loop
            payload = query.payload.to_bytes() if query.payload is not None else b""
            loop.call_soon_threadsafe(self._answer, query, str(query.key_expr), reply_suffix,
                                      payload, handler)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def _answer(self, query: zenoh.Query, key: str, reply_suffix: Callable[[str], str],
                payload: bytes, handler: Callable[[str, bytes], bytes]) -> None:
        try:
            refused = self.check_error(key, payload)
            if refused is not None:
                self.reject_error(f"{key} (query)", refused)
                query.reply_err(f"refused: {refused}".encode())
                return
            try:
                reply = handler(key, payload)
            except (WireError, ProtocolError) as exc:  # a query that checks out but is wrong
                self.reject_error(f"{key} (query)", exc)
                query.reply_err(f"refused: {exc}".encode())
                return
            if self.auth is not None:
                reply = self.auth.seal(key, reply_suffix(key[len(self._base):]), reply)
            query.reply(key, reply)
        except zenoh.ZError as exc:  # the asker gave up (its timeout): nothing to answer
            log(self.config.label, f"could not answer a query on {key}: {exc}", logging.DEBUG)
        finally:
            query.drop()

    def sent_at(self) -> float | None:
        """When the sample being handled (of :meth:`subscribe_frames`) was put, on the loop's
        clock (agentcomm.transport.bridge.sent_at); None outside such a handler."""
        return self.inbox.sent_at if self.inbox is not None else None

    def queue_depth(self) -> int:
        """The Zenoh samples the process found waiting at its last wake-up."""
        return self.inbox.last_batch if self.inbox is not None else 0

    def subscribe_liveliness(self, key: str, handler: Callable[[str, bytes, bool], None]):
        bridge = Bridge(self.inbox, handler, on_error=self.fail)
        self._declared.append(bridge.subscribe_liveliness(self.session, key))
        return bridge

    def put(self, key: str, payload: bytes, via: str | None = None) -> None:
        """Publish ``payload`` on ``key``; messages for one key within one loop iteration go
        out together as one frame (agentcomm/protocol/framing.py) unless frames are off.

        ``via``: a message sealed for ``key`` travels in the frame put on ``via`` instead, with
        those of other keys put the same way (the environment's observations of one step in
        one sample, issue 11); receivers pick theirs (:meth:`subscribe_addressed`)."""
        if self.auth is not None:
            payload = self.auth.seal(key, key[len(self._base):], payload)
        if via is not None:
            key = via
        if not self.frames:
            self._put_now(key, payload)
            return
        box = self._outbox.get(key)
        if box is None:
            self._outbox[key] = [payload]
        else:
            box.append(payload)
        if not self._flush_scheduled and not (self.inbox is not None and self.inbox.draining):
            self._flush_scheduled = True
            self.loop.call_soon(self.flush)

    def _flush_after_drain(self) -> None:
        """What the handlers of one wake-up put, out at its end (no extra loop iteration)."""
        if self._outbox and not self._flush_scheduled:
            self.flush()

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

    def query_configs(self, timeout: float, key: str | None = None) -> list[dict[str, Any]]:
        """Every role's hello (claims, pid, token id) from the config queryables of this run
        (or of ``key``); a reply whose tags do not check out is rejected, as is one whose
        claims name another role than its key.  Blocks up to ``timeout``."""
        out, bad = self._query(timeout, key)
        for why, kind in bad:
            self.reject(why, kind)
        return out

    async def hellos(self, timeout: float, key: str | None = None) -> list[dict[str, Any]]:
        """:meth:`query_configs` without blocking the loop (the query runs in a thread)."""
        out, bad = await self.loop.run_in_executor(None, self._query, timeout, key)
        for why, kind in bad:
            self.reject(why, kind)
        return out

    async def confirm_alive(self, role: str, ident: str, token: str,
                            timeout: float | None = None) -> bool:
        """Whether the role still answers with the hello of token ``token``: a liveliness
        token that went away while its role answers was withdrawn by someone else.

        The wait is one lease by default: a role that is really gone has no queryable left,
        so the query ends at once, and only a live role starved of CPU (a loaded host) takes
        long to answer; it gets the same grace its transport gives it."""
        if timeout is None:
            timeout = lease_ms() / 1000.0
        try:
            found = await self.hellos(timeout, self.keys.config(role, ident))
        except Exception:  # noqa: BLE001 - a session closing under us: not alive
            return False
        return any(h.get("token") == token for h in found)

    # -- the environment a role serves (issue 10: roles not kept exit after it) ------------------
    def environment_changed(self, plan: dict[str, Any]) -> None:
        """A new run's plan: watch that environment's liveliness token (its pid and token
        are in the signed plan).  When it goes away (confirmed by its silence), a role the
        environment did not keep (``--keep-roles``) exits saying why; a kept one waits for
        the next run."""
        self.plan_nonce = plan.get("nonce")
        self.env_watch = {"pid": plan.get("pid"), "token": plan.get("token"),
                          "keep": bool(plan.get("keep_roles"))}
        if self._env_alive_sub is None and self.session is not None:
            bridge = Bridge(self.inbox, self._on_env_alive, on_error=self.fail)
            self._env_alive_sub = bridge.subscribe_liveliness(
                self.session, f"{self.keys.base}/alive/env/**")
            self._declared.append(self._env_alive_sub)

    def _on_env_alive(self, key: str, _payload: bytes, deleted: bool) -> None:
        w = self.env_watch
        parsed = self.keys.parse_alive(key)
        if not deleted or w is None or parsed is None:
            return
        _, _, pid, token = parsed
        if pid != w["pid"] or token != w["token"]:
            self.reject(f"{key}: liveliness token that the environment did not announce "
                        "went away (ignored)", RejectKind.FAKE_TOKEN)
            return
        self._tasks.append(self.loop.create_task(self._env_gone(pid, token)))

    async def _env_gone(self, pid: int, token: str) -> None:
        if await self.confirm_alive("env", "env", token):
            self.reject(f"the environment's liveliness token (pid {pid}) was withdrawn but the "
                        "environment still answers: forged withdrawal, ignored",
                        RejectKind.FAKE_TOKEN)
            return
        # Its last messages (ctl/stop at the end of a run) may still be on their way: the
        # token's withdrawal and the data travel separately.
        await asyncio.sleep(0.5)
        w = self.env_watch
        if w is None or w["token"] != token or self.stop.is_set():
            return  # a newer run has begun meanwhile, or the run ended normally
        if w["keep"]:
            log(self.config.label, f"the environment (pid {pid}) is gone; kept for the next "
                                   "run (--keep-roles)")
            return
        self.fail(RoleFailure(f"the environment (pid {pid}) is gone and did not keep this "
                              "role (no --keep-roles): exiting"))

    def _query(self, timeout: float, key: str | None
               ) -> tuple[list[dict[str, Any]], list[tuple[str, RejectKind]]]:
        """(the hellos that check out, (reason, kind) of each reply refused)."""
        out: list[dict[str, Any]] = []
        bad: list[tuple[str, RejectKind]] = []
        for reply in self._get(key or self.keys.config_all(), timeout):  # every role's
            if reply.ok is None:
                continue
            k, payload = str(reply.ok.key_expr), reply.ok.payload.to_bytes()
            if k == self.keys.config(self.config.role, self.config.ident):
                continue  # our own hello
            refused = self.check_error(k, payload)
            if refused is not None:
                bad.append((f"{k}: {refused}", refused.kind))
                continue
            try:
                _, body = decode_control(payload)
            except WireError as exc:
                bad.append((f"{k}: bad hello: {exc}", exc.kind))
                continue
            if k != self.keys.config(str(body.get("role")), str(body.get("id"))):
                bad.append((f"{k}: bad hello: claims of {body.get('role')} {body.get('id')} on "
                            f"{k}", RejectKind.SPOOFED_SENDER))
                continue
            out.append(body)
        return out, bad

    # -- errors ---------------------------------------------------------------------------------
    def fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
        self.stop.set()

    def reject(self, why: str, kind: RejectKind) -> None:
        """Count by kind and log (rate-limited) a malformed or unexpected message; never
        crash."""
        why = printable(why, 600)  # reasons quote network text; they are logged and published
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

    def publish_rejections(self, final: bool = False) -> bytes:
        """Publish the rejection counts by kind on ``ctl/rejected/<role>/<id>`` (the proxy
        hands them to its recorder); ``final``: the last report, as the role exits.  Returns
        the report (unsealed)."""
        from agentcomm.protocol.hostile import rejection_report
        c = self.config
        report = rejection_report(c.role, c.ident, os.getpid(), self.rejections, final)
        self.put(self._rejected_key, report)
        return report

    @property
    def _rejected_key(self) -> str:
        """Where this role's rejection counts go (``ctl/rejected/<role>/<id>``)."""
        return self.keys.ctl(f"rejected/{self.config.role}/{self.config.ident}")

    async def _send_final_rejections(self) -> None:
        """The last counts, as the role exits: published for whoever watches, then handed to
        the recorder (the proxy) as a query that it answers once they are in the recording,
        asked again if no acknowledgement comes.  A put made right before the session closes
        was seen lost about once in a hundred runs of the hostile-input test, and a recording
        must hold every role's last counts (docs/decisions.md, "Acknowledged final counts")."""
        from agentcomm.protocol.hostile import ack_problem
        c = self.config
        key = self._rejected_key
        total = self.rejections.total
        report = self.publish_rejections(final=True)
        self.flush()  # now: the session closes before the loop would run it
        if c.role in ("proxy", "up") or self.interrupted:
            # The recorder writes its own; `up` outlives the recorder by design; a signal
            # asks for a prompt exit.
            return
        sealed, why = self.seal(key, report), "no answer"
        for _ in range(FINAL_TRIES):
            replies = await self.loop.run_in_executor(None, self._ask, key, sealed, FINAL_ACK_S)
            problems = []
            for ok, data in replies:
                if not ok:
                    problems.append(f"refused: {printable(data.decode(errors='replace'), 200)}")
                    continue
                refused = self.check_error(key, data, key[len(self._base):] + "/ack")
                problem = str(refused) if refused else ack_problem(data, c.role, c.ident, total)
                if problem is None:
                    return
                problems.append(problem)
            why = "; ".join(problems) or "no recorder answered"
        log(c.label, f"the recorder did not acknowledge the final rejection counts ({total}) "
                     f"in {FINAL_TRIES} tries of {FINAL_ACK_S:g} s: {why}", logging.WARNING)

    def _ask(self, key: str, payload: bytes, timeout: float) -> list[tuple[bool, bytes]]:
        """Every reply to a query on ``key`` with ``payload``, as (ok, bytes); blocks up to
        ``timeout`` (run in a thread)."""
        return [(True, r.ok.payload.to_bytes()) if r.ok is not None
                else (False, r.err.payload.to_bytes()) for r in self._get(key, timeout, payload)]

    def _get(self, key: str, timeout: float, payload: bytes | None = None):
        """The replies of every queryable on ``key`` (the default target, BEST_MATCHING,
        asks one), unconsolidated; blocks up to ``timeout`` as they are read."""
        return self.session.get(key, payload=payload, target=zenoh.QueryTarget.ALL,
                                consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout)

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


def encode_control_fast(sender: int, body: dict) -> bytes:
    """A run-wide CONTROL message (episode 0, to broadcast) carrying ``body``."""
    from agentcomm.wire import encode_control
    return encode_control(Kind.CONTROL, sender=sender, receiver=0xFFFF, stamp=0, episode=0,
                          body=body)


def raise_net(exc: Exception) -> RoleFailure:
    return RoleFailure(str(exc)) if isinstance(exc, NetError) else RoleFailure(repr(exc))
