"""Rewrite a recording message by message (to tamper with it in tests)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer


def rewrite(src: Path, dst: Path,
            edit: Callable[[str, dict[str, Any]], dict[str, Any] | None]) -> int:
    """Copy ``src`` to ``dst``; every JSON message goes through ``edit(topic, obj)`` (return
    the object to write, or None to leave it out).  Returns how many messages ``edit``
    changed or dropped."""
    changed = 0
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start(profile="agentcomm", library="tamper")
        summary = r.get_summary()
        sids = {sid: w.register_schema(s.name, s.encoding, s.data)
                for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0),
                                        dict(c.metadata))
                for cid, c in summary.channels.items()}
        for m in r.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        for _, ch, msg in r.iter_messages(log_time_order=False):
            data = msg.data
            if ch.message_encoding == "json":
                obj = json.loads(data)
                new = edit(ch.topic, json.loads(data))
                if new is None:
                    changed += 1
                    continue
                if new != obj:
                    changed += 1
                    data = json.dumps(new, separators=(",", ":")).encode()
            w.add_message(cids[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()
    return changed
