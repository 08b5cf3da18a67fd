"""The Zenoh side of ``agentcomm bridge``: two sessions and everything forwarded between them.

Side A and side B are two sessions, each a client of its own router, or two sessions on one
router with different ``namespace`` options (Zenoh 1.x prefixes every key expression of a
session with its namespace and strips it from what the session receives, so side A's
``robot1/odom`` and side B's ``robot1/odom`` are different keys on the router).

* Samples: one subscriber per (direction, key expression) on the source side, every decision
  from :class:`agentcomm.protocol.relay.Relay`, delivery on the other side at once or at its
  due time from one scheduler thread.  Kind (put/delete), encoding, attachment, priority,
  congestion control and express are kept; the payload is opaque bytes.
* Loop safety by session identity: every subscriber and queryable of the bridge is declared with
  ``allowed_origin=Locality.REMOTE`` and every get with ``allowed_destination=REMOTE``, so a
  session never hears what the bridge itself published on it (a router never sends a message
  back to the face it came from).  Attachments stay the application's own.
* Queries: a queryable on the source side per key expression forwards each get to the other
  side and its replies back, unimpaired (docs/decisions.md, issue 18).
* Liveliness: tokens on one side are mirrored by tokens the bridge declares on the other; the
  keys it mirrored into a side are ignored when that side's liveliness subscriber reports them.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import zenoh

from agentcomm.protocol.fidelity import LatenessMeter
from agentcomm.protocol.relay import A_TO_B, B_TO_A, LATE_MS, Decision, Relay
from agentcomm.transport.session import Endpoints, NetError, open_session

log = logging.getLogger(__name__)

#: How long a forwarded get waits for the other side's replies.
QUERY_TIMEOUT_S = 10.0


def keyexpr_matches(rule: str, key: str) -> bool:
    """Whether key ``key`` lies in rule key expression ``rule`` (Zenoh's own semantics)."""
    return zenoh.KeyExpr(rule).intersects(zenoh.KeyExpr(key))


def check_keyexpr(text: str, flag: str) -> str:
    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        raise NetError(f"{flag} {text!r} is not a Zenoh key expression ({exc}); e.g. "
                       "'robot1/**' or 'robot1/*/odom'") from None
    return text


@dataclass(frozen=True)
class Side:
    """How the bridge reaches one side: endpoints plus an optional namespace."""

    name: str                          # "a" or "b"
    endpoints: Endpoints
    namespace: str | None = None

    def open(self) -> zenoh.Session:
        ep = self.endpoints
        if self.namespace:
            ep = Endpoints(mode=ep.mode, listen=ep.listen, connect=ep.connect,
                           multicast=ep.multicast, lease_ms=ep.lease_ms,
                           extra={**ep.extra, "namespace": self.namespace})
        return open_session(ep)


@dataclass(frozen=True)
class Forwarded:
    """What the recorder gets for every sample: the decision and when it happened."""

    decision: Decision
    kind: str                          # put | delete
    encoding: str
    arrived_ns: int                    # wall clock (time.time_ns) at the bridge
    sent_ns: int | None                # when it was put on the other side (None: not sent)
    payload: bytes | None              # only when the recorder asks for payloads


class _Scheduler:
    """One thread that runs callables at their due time (monotonic), in due then FIFO order."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._abandon: dict[int, Callable[[], None]] = {}
        self._cv = threading.Condition()
        self._seq = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="bridge-scheduler", daemon=True)
        self._thread.start()

    def at(self, due: float, fn: Callable[[], None],
           abandon: Callable[[], None] | None = None) -> None:
        """Run ``fn`` at ``due``; ``abandon`` instead if the scheduler closes first."""
        with self._cv:
            heapq.heappush(self._heap, (due, self._seq, fn))
            if abandon is not None:
                self._abandon[self._seq] = abandon
            self._seq += 1
            if self._heap[0][2] is fn:  # only a new earliest deadline changes the wait
                self._cv.notify()

    def pending(self) -> int:
        with self._cv:
            return len(self._heap)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stop:
                    if self._heap:
                        wait = self._heap[0][0] - time.monotonic()
                        if wait <= 0:
                            break
                        self._cv.wait(wait)
                    else:
                        self._cv.wait()
                if self._stop:
                    return
                # everything already due in one go: one lock round per batch, not per sample
                now = time.monotonic()
                due = []
                while self._heap and self._heap[0][0] <= now:
                    _, seq, fn = heapq.heappop(self._heap)
                    self._abandon.pop(seq, None)
                    due.append(fn)
            for fn in due:
                try:
                    fn()
                except Exception:  # a failed put must not stop the other deliveries
                    log.exception("bridge: a delayed delivery failed")

    def close(self, drain_s: float) -> None:
        """Run what falls due within ``drain_s`` seconds, then stop; what is left gets its
        ``abandon`` callable (the recorder hears of it: nothing recorded is lost)."""
        deadline = time.monotonic() + drain_s
        while self.pending() and time.monotonic() < deadline:
            time.sleep(0.01)
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=5)
        with self._cv:
            left = [self._abandon.pop(seq) for _, seq, _ in sorted(self._heap)
                    if seq in self._abandon]
            self._heap.clear()
        for fn in left:
            try:
                fn()
            except Exception:
                log.exception("bridge: accounting for an unsent sample failed")


class BridgeLink:
    """Two open sessions and the forwarding between them (see the module doc)."""

    def __init__(self, a: Side, b: Side, keyexprs: Sequence[str], relay: Relay, *,
                 directions: Sequence[str] = (A_TO_B, B_TO_A), queries: bool = True,
                 liveliness: bool = True,
                 on_forward: Callable[[Forwarded], None] | None = None,
                 keep_payload: bool = False) -> None:
        self.relay = relay
        self.on_forward = on_forward
        self.keep_payload = keep_payload
        self._lock = threading.Lock()
        self._sched = _Scheduler()
        self._closed = False
        self.sessions: dict[str, zenoh.Session] = {}
        self._decls: list = []
        self._tokens: dict[tuple[str, str], object] = {}
        self.counts = {"forwarded": 0, "dropped": 0, "unsent": 0, "queries": 0, "replies": 0,
                       "tokens": 0}
        self._count_lock = threading.Lock()
        #: the fidelity monitor, live: every put against its intended time (monotonic)
        self.timing = LatenessMeter(tolerance_ms=LATE_MS)
        try:
            self.sessions["a"] = a.open()
            self.sessions["b"] = b.open()
            for direction in directions:
                src, dst = ("a", "b") if direction == A_TO_B else ("b", "a")
                for ke in keyexprs:
                    self._declare(direction, src, dst, ke, queries, liveliness)
        except BaseException:
            self.close(0.0)
            raise

    def _declare(self, direction: str, src: str, dst: str, ke: str, queries: bool,
                 liveliness: bool) -> None:
        s = self.sessions[src]
        self._decls.append(s.declare_subscriber(
            ke, lambda sample: self._on_sample(direction, dst, sample),
            allowed_origin=zenoh.Locality.REMOTE))
        if queries:
            self._decls.append(s.declare_queryable(
                ke, lambda query: self._query_thread(dst, query),
                allowed_origin=zenoh.Locality.REMOTE))
        if liveliness:
            self._decls.append(s.liveliness().declare_subscriber(
                ke, lambda sample: self._on_token(src, dst, sample), history=True))

    # --- samples -----------------------------------------------------------------------------

    def _on_sample(self, direction: str, dst: str, sample: zenoh.Sample) -> None:
        if self._closed:
            return
        arrived = time.monotonic()
        arrived_ns = time.time_ns()
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        with self._lock:
            d = self.relay.decide(direction, key, len(payload))
        kind = "delete" if sample.kind == zenoh.SampleKind.DELETE else "put"
        enc = str(sample.encoding)
        keep = payload if self.keep_payload else None
        if not d.delivered:
            self._count("dropped")
            self._record(Forwarded(d, kind, enc, arrived_ns, None, keep))
            return
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        qos = dict(priority=sample.priority, congestion_control=sample.congestion_control,
                   express=sample.express)

        def send() -> None:
            if self._closed:
                return
            session = self.sessions[dst]
            if kind == "delete":
                session.delete(key, attachment=attachment, **qos)
            else:
                session.put(key, payload, encoding=sample.encoding, attachment=attachment,
                            **qos)
            with self._count_lock:
                self.counts["forwarded"] += 1
                self.timing.event(due, time.monotonic())
            self._record(Forwarded(d, kind, enc, arrived_ns, time.time_ns(), keep))

        def unsent() -> None:   # the bridge stopped before its due time: recorded as unsent
            self._count("unsent")
            self._record(Forwarded(d, kind, enc, arrived_ns, None, keep))

        due = arrived + d.delay_ms / 1000.0
        if d.delay_ms <= 0:
            send()
        else:
            self._sched.at(due, send, unsent)

    def _count(self, what: str) -> None:
        with self._count_lock:
            self.counts[what] += 1

    def _record(self, f: Forwarded) -> None:
        if self.on_forward is not None:
            try:
                self.on_forward(f)
            except Exception:
                log.exception("bridge: recording a sample failed")

    # --- queries -----------------------------------------------------------------------------

    def _query_thread(self, dst: str, query: zenoh.Query) -> None:
        # The replies can take up to QUERY_TIMEOUT_S: never block Zenoh's callback thread.
        threading.Thread(target=self._on_query, args=(dst, query), name="bridge-get",
                         daemon=True).start()

    def _on_query(self, dst: str, query: zenoh.Query) -> None:
        if self._closed:
            return
        self._count("queries")
        kw: dict = {"timeout": QUERY_TIMEOUT_S, "allowed_destination": zenoh.Locality.REMOTE}
        if query.payload is not None:
            kw["payload"] = query.payload.to_bytes()
            if query.encoding is not None:
                kw["encoding"] = query.encoding
        if query.attachment is not None:
            kw["attachment"] = query.attachment.to_bytes()
        try:
            replies = self.sessions[dst].get(query.selector, **kw)
            for reply in replies:
                ok = reply.ok
                if ok is not None:
                    att = ok.attachment.to_bytes() if ok.attachment is not None else None
                    if ok.kind == zenoh.SampleKind.DELETE:
                        query.reply_del(ok.key_expr, attachment=att)
                    else:
                        query.reply(ok.key_expr, ok.payload.to_bytes(), encoding=ok.encoding,
                                    attachment=att)
                else:
                    query.reply_err(reply.err.payload.to_bytes(), encoding=reply.err.encoding)
                self._count("replies")
        except zenoh.ZError as exc:
            log.warning("bridge: forwarding a get on %s failed: %s", query.key_expr, exc)
        finally:
            query.drop()

    # --- liveliness --------------------------------------------------------------------------

    def _on_token(self, src: str, dst: str, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if self._closed or (src, key) in self._tokens:
                return                     # a token the bridge itself declared on this side
            if sample.kind == zenoh.SampleKind.PUT:
                if (dst, key) not in self._tokens:
                    self._tokens[(dst, key)] = self.sessions[dst].liveliness().declare_token(key)
                    self.counts["tokens"] += 1
            else:
                tok = self._tokens.pop((dst, key), None)
                if tok is not None:
                    tok.undeclare()

    # --- lifetime ----------------------------------------------------------------------------

    def close(self, drain_s: float = 1.0) -> None:
        """Deliver what falls due within ``drain_s``, then undeclare and close both sessions."""
        self._sched.close(drain_s)
        self._closed = True
        for d in self._decls:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
        with self._lock:
            for tok in self._tokens.values():
                with contextlib.suppress(zenoh.ZError):
                    tok.undeclare()
            self._tokens.clear()
        for s in self.sessions.values():
            s.close()
        self.sessions.clear()


def describe(a: Side, b: Side) -> str:
    def one(s: Side) -> str:
        ns = f" namespace {s.namespace}" if s.namespace else ""
        return f"{s.name}={json.dumps(list(s.endpoints.connect))}{ns}"
    return f"{one(a)} {one(b)}"
