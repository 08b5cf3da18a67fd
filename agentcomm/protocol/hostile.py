"""Hostile input: what a role must survive on every key it subscribes to, and how rejections
are counted.

* :func:`classify` names the kind of a rejection from its reason (``bad_magic``,
  ``truncated``, ``length``, ``msgpack``, ...), so a role can count rejections per kind;
* :class:`RejectLedger` holds those counts (and the last reason of each kind) and tells when
  they are worth publishing again;
* :class:`SequenceGuard`, :func:`stop_problem` and :func:`reject_unstarted` are the checks
  the roles make before they act on a message.

Everything here is pure (no Zenoh).  The fuzzer that makes hostile messages lives with the
tests (``tests/support/fuzzer.py``); reading rejection counts back from a recording lives in
:mod:`agentcomm.record.rejections`.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

from agentcomm.wire import (
    COORDINATOR,
    ENVIRONMENT,
    Kind,
    encode_control,
)

_HEADER = struct.Struct("!2sBBHHHHBBII")
PROXY = 0xFFFF  # the proxy's node id on the wire (agentcomm.protocol.lockstep.PROXY = BROADCAST)

#: (kind, words any of which in a rejection reason mark it), first match wins.
KINDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # issue 10: authentication, the published plan, liveliness tokens no hello announced
    ("bad_tag", ("bad tag", "unauthenticated message")),
    ("not_planned", ("not in the published plan", "before any plan")),
    ("fake_token", ("liveliness token",)),
    ("truncated", ("truncated",)),
    ("frame", ("frame",)),
    ("bad_magic", ("bad magic",)),
    ("bad_version", ("bad version",)),
    ("oversized", ("exceeds max_body", "exceeds max_elements", "too large")),
    ("length", ("disagrees", "canonical encoding", "payload of", "expected length")),
    ("nested", ("nested", "depth")),
    ("msgpack", ("msgpack",)),
    ("bad_kind", ("not a valid kind", "kind ", "encoding ")),
    ("wrong_episode", ("never started", "not in flight", "unknown episode")),
    ("spoofed_sender", ("from node", "on agentcomm/", "not one of its senders", "sender",
                        "not a sender", "not a receiver")),
    ("replay", ("replay", "sequence", "seq ", "old step", "duplicate")),
    ("wrong_step", ("for step", "at step", "while the")),
)


def classify(reason: str) -> str:
    """The kind of a rejection, from its reason text (``other`` if none matches)."""
    low = reason.lower()
    for kind, words in KINDS:
        if any(w in low for w in words):
            return kind
    return "other"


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

    def add(self, reason: str) -> str:
        kind = classify(reason)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.last[kind] = reason[:300]
        self.total += 1
        return kind

    def due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.total != self._published_total and now - self._published_at >= self.interval

    def report(self, now: float | None = None) -> dict:
        """The counts as a message body (and mark them published)."""
        self._published_total = self.total
        self._published_at = time.monotonic() if now is None else now
        return {"total": self.total, "counts": dict(self.counts), "last": dict(self.last)}


# --- checks the roles make -------------------------------------------------------------------


def stop_problem(payload: bytes) -> str | None:
    """Why a message on ``ctl/stop`` is not a genuine stop (None if it is one): it must be a
    well-formed CONTROL message from the environment."""
    from agentcomm.wire import WireError, decode_control
    try:
        header, _ = decode_control(payload)
    except WireError as exc:
        return f"bad stop: {exc}"
    if header.kind is not Kind.CONTROL or header.sender != ENVIRONMENT:
        return f"stop from node {header.sender} ({header.kind.name}), not from the environment"
    if header.episode != 0:  # run-wide control messages carry episode 0
        return f"stop for unknown episode {header.episode} (a stop is run-wide: episode 0)"
    return None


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


def rejection_report(role: str, ident: str, pid: int, ledger: RejectLedger) -> bytes:
    """The ``ctl/rejected/<role>/<id>`` message: a role's rejection counts by kind."""
    body = {"role": role, "id": ident, "pid": pid, **ledger.report()}
    return encode_control(Kind.CONTROL, sender=node_of_role(role, ident), receiver=0xFFFF,
                          stamp=0, episode=0, body=body)


def reject_unstarted(rt, early: dict[int, list]) -> int:
    """At exit: count the messages still held for episodes that never started (a wrong
    episode id) as rejections; returns how many."""
    n = 0
    for ep in sorted(early):
        for key, _ in early[ep]:
            rt.reject(f"{key}: episode {ep} never started")
            n += 1
    early.clear()
    return n
