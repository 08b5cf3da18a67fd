"""Hostile input: what a role must survive on every key it subscribes to, and how rejections
are counted.

* every rejection has a :class:`~agentcomm.wire.RejectKind` (``bad_magic``, ``truncated``,
  ``length``, ``msgpack``, ...), carried by the error that caused it (:func:`kind_of`), never
  read from its text, so a role counts rejections per kind;
* :class:`RejectLedger` holds those counts (and the last reason of each kind) and tells when
  they are worth publishing again;
* :class:`SequenceGuard`, :func:`check_stop` and :func:`reject_unstarted` are the checks
  the roles make before they act on a message.

Everything here is pure (no Zenoh).  The fuzzer that makes hostile messages lives with the
tests (``tests/support/fuzzer.py``); reading rejection counts back from a recording lives in
:mod:`agentcomm.record.rejections`.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

from agentcomm.protocol.lockstep import ProtocolError
from agentcomm.wire import (
    COORDINATOR,
    ENVIRONMENT,
    Kind,
    RejectKind,
    WireError,
    decode_control,
    encode_control,
)

_HEADER = struct.Struct("!2sBBHHHHBBII")
PROXY = 0xFFFF  # the proxy's node id on the wire (agentcomm.protocol.lockstep.PROXY = BROADCAST)


def kind_of(exc: BaseException) -> RejectKind:
    """The kind of the rejection an exception raised while handling a message: the kind it
    carries (WireError, ProtocolError), BAD_BODY for a body without the fields it needs."""
    if isinstance(exc, WireError | ProtocolError):
        return exc.kind
    if isinstance(exc, KeyError | IndexError | TypeError | ValueError):
        return RejectKind.BAD_BODY
    return RejectKind.OTHER


@dataclass
class RejectLedger:
    """Rejections of one role, by kind; ``due()`` says when to publish the counts again
    (at most every ``interval`` seconds, and only when they changed)."""

    interval: float = 1.0
    counts: dict[str, int] = field(default_factory=dict)
    last: dict[str, str] = field(default_factory=dict)
    total: int = 0
    _published_total: int = 0
    _published_at: float = 0.0

    def add(self, reason: str, kind: RejectKind) -> str:
        """Count a rejection of ``kind``; ``reason`` is kept as the last one of its kind."""
        k = kind.value
        self.counts[k] = self.counts.get(k, 0) + 1
        self.last[k] = reason[:300]
        self.total += 1
        return k

    def due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.total != self._published_total and now - self._published_at >= self.interval

    def report(self, now: float | None = None) -> dict:
        """The counts as a message body (and mark them published)."""
        self._published_total = self.total
        self._published_at = time.monotonic() if now is None else now
        return {"total": self.total, "counts": dict(self.counts), "last": dict(self.last)}


# --- checks the roles make -------------------------------------------------------------------


def check_stop(payload: bytes) -> None:
    """Raise (WireError, ProtocolError) unless a message on ``ctl/stop`` is a genuine stop: a
    well-formed CONTROL message from the environment, for episode 0."""
    from agentcomm.wire import decode_control
    header, _ = decode_control(payload)
    if header.kind is not Kind.CONTROL or header.sender != ENVIRONMENT:
        raise ProtocolError(f"stop from node {header.sender} ({header.kind.name}), not from "
                            "the environment", RejectKind.SPOOFED_SENDER)
    if header.episode != 0:  # run-wide control messages carry episode 0
        raise ProtocolError(f"stop for unknown episode {header.episode} (a stop is run-wide: "
                            "episode 0)", RejectKind.WRONG_EPISODE)


class SequenceGuard:
    """Per-link sequence numbers of one episode: a copy whose sequence number is not the next
    one expected on its link is a replay (or a forgery) and is refused; the counter then stays
    where it was, so the genuine copy is still accepted."""

    def __init__(self) -> None:
        self.next: dict[tuple[int, int], int] = {}

    def problem(self, sender: int, receiver: int, seq: int) -> str | None:
        want = self.next.get((sender, receiver), 0)
        if seq != want:
            return (f"replayed or out-of-sequence copy on link {sender}->{receiver}: seq {seq}, "
                    f"expected {want}")
        return None

    def accept(self, sender: int, receiver: int) -> None:
        key = (sender, receiver)
        self.next[key] = (self.next.get(key, 0) + 1) % 65536


def node_of_role(role: str, ident: str) -> int:
    """The wire node id a role signs its own control messages with."""
    if role == "env":
        return ENVIRONMENT
    if role == "coordinator":
        return COORDINATOR
    if role == "agent" and ident.isdigit():
        return int(ident)
    return PROXY  # the proxy (and the supervisor, which publishes nothing of the protocol)


def rejection_report(role: str, ident: str, pid: int, ledger: RejectLedger,
                     final: bool = False) -> bytes:
    """The ``ctl/rejected/<role>/<id>`` message: a role's rejection counts by kind;
    ``final`` marks the last one, sent as the role exits (nothing is counted after it)."""
    body = {"role": role, "id": ident, "pid": pid, "final": final, **ledger.report()}
    return encode_control(Kind.CONTROL, sender=node_of_role(role, ident), receiver=0xFFFF,
                          stamp=0, episode=0, body=body)


def check_final_report(suffix: str, message: bytes) -> tuple[str, str, dict]:
    """``(role, id, body)`` of a final rejection report handed to the recorder as a query on
    ``ctl/rejected/<role>/<id>`` (``suffix``, below ``agentcomm/<run>/``); raises WireError or
    ProtocolError unless it is a well-formed final report of the role its key names."""
    parts = suffix.split("/")
    if len(parts) != 4 or parts[:2] != ["ctl", "rejected"]:
        raise ProtocolError(f"final report asked on {suffix!r}, expected "
                            "ctl/rejected/<role>/<id>", RejectKind.OTHER)
    role, ident = parts[2], parts[3]
    header, body = decode_control(message)
    if (str(body.get("role")), str(body.get("id"))) != (role, ident) or \
            header.sender != node_of_role(role, ident):
        raise ProtocolError(f"report of {body.get('role')} {body.get('id')} (node "
                            f"{header.sender}) asked on {suffix}", RejectKind.SPOOFED_SENDER)
    if body.get("final") is not True or not isinstance(body.get("total"), int):
        raise ProtocolError(f"report on {suffix} is not a final report with a total",
                            RejectKind.BAD_BODY)
    return role, ident, body


def final_ack(role: str, ident: str, total: int) -> bytes:
    """The recorder's reply to a final report: it is in the recording, with ``total``."""
    return encode_control(Kind.CONTROL, sender=PROXY, receiver=node_of_role(role, ident),
                          stamp=0, episode=0,
                          body={"ack": "final", "role": role, "id": ident, "total": total})


def ack_problem(message: bytes, role: str, ident: str, total: int) -> str | None:
    """Why a reply does not acknowledge ``role`` ``ident``'s final report of ``total``
    rejections (None: it does)."""
    try:
        header, body = decode_control(message)
    except WireError as exc:
        return f"malformed acknowledgement: {exc}"
    if header.sender != PROXY or body.get("ack") != "final":
        return f"not the recorder's acknowledgement (node {header.sender}, {body.get('ack')!r})"
    got = (str(body.get("role")), str(body.get("id")), body.get("total"))
    if got != (role, ident, total):
        return f"acknowledges {got[0]} {got[1]} with total {got[2]}, not {role} {ident} {total}"
    return None


def reject_unstarted(rt, early: dict[int, list]) -> int:
    """At exit: count the messages still held for episodes that never started (a wrong
    episode id) as rejections; returns how many."""
    n = 0
    for ep in sorted(early):
        for key, _ in early[ep]:
            rt.reject(f"{key}: episode {ep} never started", RejectKind.WRONG_EPISODE)
            n += 1
    early.clear()
    return n
