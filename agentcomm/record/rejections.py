"""Rejection counts read back from a recording: what each role refused, by kind.

The proxy records every role's ``ctl/rejected/<role>/<id>`` report; ``agentcomm info``
shows the last one per role.
"""

from __future__ import annotations

from pathlib import Path

from agentcomm.record.reader import messages
from agentcomm.wire import WireError, decode_control

REJECTED_TOPIC = "/agentcomm/wire/ctl/rejected/"


def recorded_rejections(path: Path, channels: dict[str, int] | None = None) -> dict[str, dict]:
    """The last rejection counts of every role in a recording ({"agent 0": {"total": ...,
    "counts": {kind: n}, "last": {kind: reason}}}), from the proxy's
    ``/agentcomm/wire/ctl/rejected/<role>/<id>`` channels; {} if there are none."""
    topics = {t for t in (channels or {}) if t.startswith(REJECTED_TOPIC)}
    if channels is not None and not topics:
        return {}
    out: dict[str, dict] = {}
    for m in messages(path, topics=topics or None):
        if not m.topic.startswith(REJECTED_TOPIC):
            continue
        try:
            _, body = decode_control(m.raw)
        except WireError:
            continue
        who = f"{body.get('role')} {body.get('id')}"
        counts = body.get("counts")
        if isinstance(counts, dict) and body.get("total", 0) >= out.get(who, {}).get("total", 0):
            out[who] = {"total": int(body.get("total", 0)),
                        "counts": {str(k): int(v) for k, v in counts.items()},
                        "last": {str(k): str(v) for k, v in (body.get("last") or {}).items()}}
    return dict(sorted(out.items()))
