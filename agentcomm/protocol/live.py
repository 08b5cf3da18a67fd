"""Live control of the proxy's channel (``agentcomm ctl get|set``; issue 13), the pure part.

An operator asks the proxy on ``ctl/channel`` (a Zenoh query, signed with the operator's pair
key with the proxy, agentcomm.protocol.auth) to show or change its channel, as ``tc qdisc
change`` changes a link.  A change the proxy takes applies at a step boundary, so a run stays
deterministic and replayable:

* every episode in flight takes it from the next step the proxy transmits (its channel is
  swapped for one whose schedule has the change from that step on,
  agentcomm.channel.schedule.rescheduled); every episode started later has it from step 0;
* each application is recorded (``/agentcomm/control``: the change, when it was taken, the
  episode and its first step), and ``replay`` appends the same schedule changes.

Changes accumulate: the second ``set`` adds to the first (a later change wins where both set a
field).  Nothing here does I/O; :class:`LiveControl` is the proxy's ledger of changes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agentcomm.wire import RejectKind, WireError

#: Operations of a ``ctl/channel`` query.
OPS = ("get", "set")
#: Nonces remembered against replayed requests (a run takes few changes).
MAX_NONCES = 100_000


class ControlError(WireError):
    """A control request the proxy refuses; the message says why (sent back to the asker)."""


@dataclass(frozen=True)
class LiveChange:
    """One change the proxy took: its number (1, 2, ...), when (Unix ns), the fields it sets
    and who asked (``operator`` with a checked tag, ``insecure`` in an --insecure run)."""

    number: int
    time_ns: int
    values: dict[str, Any]
    origin: str

    def record(self, episode: int, step: int) -> dict[str, Any]:
        """The ``/agentcomm/control`` record of the change applied to ``episode`` from
        ``step`` (episode -1: taken, applied to no episode yet)."""
        return {"change": self.number, "time_ns": self.time_ns, "episode": episode,
                "step": step, "values": self.values, "origin": self.origin}


def request(op: str, nonce: str, values: dict[str, Any] | None = None) -> dict[str, Any]:
    """The body of a ``ctl/channel`` query."""
    body: dict[str, Any] = {"op": op, "nonce": nonce}
    if values is not None:
        body["values"] = values
    return body


def parse_request(body: Any) -> tuple[str, str, dict[str, Any]]:
    """(op, nonce, values) of a query body; raises ControlError (bad_body)."""
    if not isinstance(body, dict) or body.get("op") not in OPS:
        raise ControlError(f"control request needs op {' or '.join(OPS)}", RejectKind.BAD_BODY)
    nonce, values = body.get("nonce"), body.get("values", {})
    if not isinstance(nonce, str) or not 8 <= len(nonce) <= 64:
        raise ControlError("control request needs a nonce of 8 to 64 characters",
                           RejectKind.BAD_BODY)
    if not isinstance(values, dict) or not all(isinstance(k, str) for k in values):
        raise ControlError("control request values must be a map of settings",
                           RejectKind.BAD_BODY)
    if body["op"] == "set" and not values:
        raise ControlError("set changes nothing: give at least one channel flag",
                           RejectKind.BAD_BODY)
    return body["op"], nonce, {k: tuple(v) if isinstance(v, list) else v
                               for k, v in values.items()}


@dataclass
class LiveControl:
    """The proxy's live changes, in the order taken, and the nonces already seen."""

    changes: list[LiveChange] = field(default_factory=list)
    _nonces: set[str] = field(default_factory=set)

    def take(self, values: dict[str, Any], nonce: str, time_ns: int, origin: str,
             check: Callable[[dict[str, Any]], None]) -> LiveChange:
        """Take a change: ``check(values)`` raises (a SettingsError naming the flag) for values
        the run's settings cannot take; a nonce seen before is a replayed request."""
        if nonce in self._nonces:
            raise ControlError("control request replayed (its nonce was seen before)",
                               RejectKind.REPLAY)
        check(values)
        if len(self._nonces) < MAX_NONCES:
            self._nonces.add(nonce)
        change = LiveChange(len(self.changes) + 1, time_ns, dict(values), origin)
        self.changes.append(change)
        return change

    def merged(self) -> dict[str, Any]:
        """Every field the changes set, the later winning."""
        out: dict[str, Any] = {}
        for c in self.changes:
            out.update(c.values)
        return out

    def from_start(self) -> list[tuple[int, dict[str, Any]]]:
        """The (step, values) changes of an episode started now: all of them, from step 0."""
        return [(0, c.values) for c in self.changes]

    def summary(self) -> list[dict[str, Any]]:
        return [{"change": c.number, "time_ns": c.time_ns, "values": c.values,
                 "origin": c.origin} for c in self.changes]


# ---------------------------------------------------------------------------------------------
# The control file: how ``agentcomm ctl --run RUN`` reaches a run that ``up`` started on this
# host.  ``up`` writes it (mode 0600, agentcomm.paths.control_file) and removes it at the end:
# the endpoint to connect to and the operator's pair key with the proxy (null: --insecure).

CONTROL_FORMAT = "agentcomm-ctl/1"


def control_file_text(run: str, connect: list[str], operator_key: str | None) -> str:
    """The control file of a run: ``operator_key`` is the operator's key file (JSON text)."""
    import json
    return json.dumps({"format": CONTROL_FORMAT, "run": run, "connect": connect,
                       "key": None if operator_key is None else json.loads(operator_key)},
                      indent=1)


def parse_control_file(text: str) -> tuple[str, list[str], str | None]:
    """(run, connect endpoints, operator key file text or None); raises ValueError."""
    import json
    try:
        doc = json.loads(text)
    except ValueError:
        raise ValueError("not a control file (JSON expected)") from None
    if not isinstance(doc, dict) or doc.get("format") != CONTROL_FORMAT:
        raise ValueError(f"not a control file (format {CONTROL_FORMAT!r} expected)")
    connect = doc.get("connect")
    if not isinstance(connect, list) or not all(isinstance(c, str) for c in connect):
        raise ValueError("malformed control file (connect must be a list of endpoints)")
    key = doc.get("key")
    return str(doc.get("run")), connect, None if key is None else json.dumps(key)
