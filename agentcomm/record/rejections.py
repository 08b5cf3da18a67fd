"""Rejection counts read back from a recording: what each role refused, by kind.

The proxy records every role's ``ctl/rejected/<role>/<id>`` report, and the final one each
role hands over as it exits (acknowledged); ``agentcomm info`` shows the last one per role.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from agentcomm.record.reader import messages
from agentcomm.wire import WireError, decode_control

REJECTED_TOPIC = "/agentcomm/wire/ctl/rejected/"


def recorded_rejections(path: Path, channels: dict[str, int] | None = None) -> dict[str, dict]:
    """The last rejection counts of every role in a recording ({"agent 0": {"total": ...,
    "final": whether they are the role's final counts, "counts": {kind: n},
    "last": {kind: reason}}}), from the proxy's
    ``/agentcomm/wire/ctl/rejected/<role>/<id>`` channels; {} if there are none."""
    topics = {t for t in (channels or {}) if t.startswith(REJECTED_TOPIC)}
    if channels is not None and not topics:
        return {}
    bodies = []
    for m in messages(path, topics=topics or None):
        if not m.topic.startswith(REJECTED_TOPIC):
            continue
        try:
            bodies.append(decode_control(m.raw)[1])
        except WireError:
            continue
    return last_counts(bodies)


def last_counts(bodies: Iterable[dict[str, Any]]) -> dict[str, dict]:
    """Per role, the counts of the reports ``bodies`` (in recording order) that stand: the
    highest total, and of equal totals a final report over an earlier one (a replay of an
    earlier report, recorded after the final one, changes nothing); bodies that are not
    reports are skipped."""
    out: dict[str, dict] = {}
    for body in bodies:
        who = f"{body.get('role')} {body.get('id')}"
        try:  # a report is a role's own message, but the recording keeps whatever came
            rank = (int(body["total"]), body.get("final") is True)
            entry = {"total": rank[0], "final": rank[1],
                     "counts": {str(k): int(v) for k, v in body["counts"].items()},
                     "last": {str(k): str(v) for k, v in (body.get("last") or {}).items()}}
        except (KeyError, TypeError, ValueError, AttributeError):
            continue
        have = out.get(who)
        if have is None or rank >= (have["total"], have["final"]):
            out[who] = entry
    return dict(sorted(out.items()))
