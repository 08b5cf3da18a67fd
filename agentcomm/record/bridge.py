"""Recording of ``agentcomm bridge``: one MCAP message per sample the bridge saw, and its
per-key-expression summary for ``agentcomm info``.

Every sample gets one JSON message on :data:`TOPIC_SAMPLE` (log time: its arrival at the
bridge): direction, key, kind, encoding, size, the rule groups that applied, the decision
(delivered / loss / queue / blocked), the planned delay and, once sent, the measured one.
Payload bytes go to :data:`TOPIC_PAYLOAD` only when asked for (``--record-payload``): a camera
stream would otherwise fill the disk.  The file is an ordinary agentcomm MCAP (profile, run
metadata), flushed every second so a killed bridge loses at most that much.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from agentcomm.record import schemas as S
from agentcomm.record.writer import package_versions

TOPIC_SAMPLE = "/agentcomm/bridge/sample"
TOPIC_PAYLOAD = "/agentcomm/bridge/payload"
BRIDGE_METADATA = "agentcomm.bridge"
FLUSH_S = 1.0

_SAMPLE_SCHEMA = {
    "type": "object",
    "properties": {
        "direction": {"type": "string"}, "key": {"type": "string"},
        "index": {"type": "integer"}, "kind": {"type": "string"},
        "encoding": {"type": "string"}, "size": {"type": "integer"},
        "groups": {"type": "array", "items": {"type": "integer"}},
        "decision": {"type": "string"}, "delay_ms": {"type": "number"},
        "queue_ms": {"type": "number"}, "measured_ms": {"type": ["number", "null"]},
    },
}


class BridgeRecorder:
    """Thread-safe writer of a bridge recording (the bridge calls :meth:`on_forward` from
    Zenoh's and its scheduler's threads)."""

    def __init__(self, path: str | Path, run: dict[str, Any], payload: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._file, compression=CompressionType.ZSTD)
        self._w.start(profile=S.PROFILE, library=f"agentcomm "
                      f"{package_versions().get('agentcomm', '')}")
        sid = self._w.register_schema(name="agentcomm.BridgeSample", encoding="jsonschema",
                                      data=json.dumps(_SAMPLE_SCHEMA).encode())
        self._sample = self._w.register_channel(TOPIC_SAMPLE, "json", sid)
        self._payload = self._w.register_channel(TOPIC_PAYLOAD, "application/octet-stream",
                                                 0) if payload else None
        meta = {"mode": "bridge", "versions": package_versions(), "created_ns": time.time_ns(),
                **run}
        self._w.add_metadata(S.RUN_METADATA, {k: v if isinstance(v, str) else json.dumps(v)
                                              for k, v in meta.items()})
        self._lock = threading.Lock()
        self._seq = 0
        self._last_flush = time.monotonic()
        self._closed = False
        self.messages = 0

    def on_forward(self, f: Any) -> None:
        """Record one :class:`agentcomm.transport.link.Forwarded`."""
        d = f.decision
        measured = (f.sent_ns - f.arrived_ns) / 1e6 if f.sent_ns is not None else None
        doc = {"direction": d.direction, "key": d.key, "index": d.index, "kind": f.kind,
               "encoding": f.encoding, "size": d.size, "groups": list(d.groups),
               "decision": d.reason, "delay_ms": round(d.delay_ms, 3),
               "queue_ms": round(d.queue_ms, 3),
               "measured_ms": None if measured is None else round(measured, 3)}
        data = json.dumps(doc, separators=(",", ":")).encode()
        with self._lock:
            if self._closed:
                return
            self._w.add_message(self._sample, log_time=f.arrived_ns, data=data,
                                publish_time=f.sent_ns or f.arrived_ns, sequence=self._seq)
            if self._payload is not None and f.payload is not None:
                self._w.add_message(self._payload, log_time=f.arrived_ns, data=f.payload,
                                    publish_time=f.arrived_ns, sequence=self._seq)
            self._seq += 1
            self.messages += 1
            if time.monotonic() - self._last_flush >= FLUSH_S:
                flush = getattr(self._w, "flush", None)
                if flush is not None:
                    flush()
                self._last_flush = time.monotonic()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if summary:
                self._w.add_metadata(BRIDGE_METADATA + ".summary",
                                     {k: json.dumps(v) for k, v in summary.items()})
            self._w.finish()
            self._file.close()


def is_bridge_recording(path: str | Path) -> bool:
    """Whether ``path`` is a bridge recording: its run metadata (written uncompressed near the
    start, before any message) says mode=bridge.  Works on unfinished files too."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return False
    return _MODE_BRIDGE in head


#: The run metadata's mode entry as MCAP serialises a string map (u32 length + bytes).
_MODE_BRIDGE = (len(b"mode").to_bytes(4, "little") + b"mode"
                + len(b"bridge").to_bytes(4, "little") + b"bridge")


def samples(path: str | Path) -> Iterator[dict[str, Any]]:
    """Every recorded sample's document, in file order (works on unfinished files too)."""
    from agentcomm.record.reader import messages
    for m in messages(path, {TOPIC_SAMPLE}):
        yield m.json()


def key_stats(path: str | Path) -> list[dict[str, Any]]:
    """Per (direction, key): samples seen, delivered, dropped by reason, delay percentiles
    (planned and measured, ms)."""
    acc: dict[tuple[str, str], dict[str, Any]] = {}
    for s in samples(path):
        a = acc.setdefault((s["direction"], s["key"]), {
            "direction": s["direction"], "key": s["key"], "sent": 0, "delivered": 0,
            "dropped": {}, "bytes": 0, "_planned": [], "_measured": []})
        a["sent"] += 1
        a["bytes"] += s["size"]
        if s["decision"] == "delivered":
            a["delivered"] += 1
            a["_planned"].append(s["delay_ms"])
            if s.get("measured_ms") is not None:
                a["_measured"].append(s["measured_ms"])
        else:
            a["dropped"][s["decision"]] = a["dropped"].get(s["decision"], 0) + 1
    out = []
    for a in sorted(acc.values(), key=lambda r: (r["direction"], r["key"])):
        for name in ("planned", "measured"):
            v = np.asarray(a.pop("_" + name), dtype=np.float64)
            a[f"{name}_ms"] = ({"p50": float(np.percentile(v, 50)),
                                "p95": float(np.percentile(v, 95)),
                                "max": float(v.max())} if v.size else None)
        out.append(a)
    return out
