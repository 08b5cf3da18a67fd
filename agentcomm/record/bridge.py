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

import base64
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from agentcomm.protocol.fidelity import LatenessMeter
from agentcomm.protocol.relay import LATE_MS
from agentcomm.record import schemas as S
from agentcomm.record.writer import package_versions

TOPIC_SAMPLE = "/agentcomm/bridge/sample"
TOPIC_PAYLOAD = "/agentcomm/bridge/payload"
BRIDGE_METADATA = "agentcomm.bridge"
#: A sample the rule delivered that the bridge stopped before sending (recorded, not lost).
UNSENT = "unsent"
FLUSH_S = 1.0


_N = {"type": "number"}
_I = {"type": "integer"}
_S = {"type": "string"}

#: Foxglove's JSON-schema reader takes no nullable or multi-type fields: a value that does not
#: apply (the measured delay of a dropped sample) is left out of the message, never null.
_SAMPLE_SCHEMA = {
    "type": "object",
    "title": "agentcomm.BridgeSample",
    "properties": {
        "direction": _S, "key": _S, "index": _I, "kind": _S, "encoding": _S, "size": _I,
        "groups": {"type": "array", "items": _I},
        "decision": {**_S, "description": "delivered | loss | queue | blocked | unsent "
                                          "(decided delivered, bridge stopped first)"},
        "delay_ms": {**_N, "description": "intended delay: arrival to due time"},
        "queue_ms": {**_N, "description": "of which waiting in a rate queue"},
        "measured_ms": {**_N, "description": "actual delay: arrival to the put (sent only)"},
        "lateness_ms": {**_N, "description": "actual - intended forwarding time (sent only)"},
    },
}
#: Payload bytes as a base64 string (Foxglove decodes ``contentEncoding: base64`` to bytes;
#: an ``application/octet-stream`` channel it cannot read at all).
_PAYLOAD_SCHEMA = {
    "type": "object",
    "title": "agentcomm.BridgePayload",
    "properties": {
        "direction": _S, "key": _S, "index": _I, "size": _I,
        "data": {"type": "string", "contentEncoding": "base64"},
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
        self._payload = None
        if payload:
            pid = self._w.register_schema(name="agentcomm.BridgePayload", encoding="jsonschema",
                                          data=json.dumps(_PAYLOAD_SCHEMA).encode())
            self._payload = self._w.register_channel(TOPIC_PAYLOAD, "json", pid)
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
        decision = d.reason
        doc = {"direction": d.direction, "key": d.key, "index": d.index, "kind": f.kind,
               "encoding": f.encoding, "size": d.size, "groups": list(d.groups),
               "decision": decision, "delay_ms": round(d.delay_ms, 3),
               "queue_ms": round(d.queue_ms, 3)}
        if f.sent_ns is not None:
            measured = (f.sent_ns - f.arrived_ns) / 1e6
            doc["measured_ms"] = round(measured, 3)
            doc["lateness_ms"] = round(measured - d.delay_ms, 3)
        elif d.delivered:
            doc["decision"] = UNSENT
        data = json.dumps(doc, separators=(",", ":")).encode()
        pdata = None
        if self._payload is not None and f.payload is not None:
            pdata = json.dumps({"direction": d.direction, "key": d.key, "index": d.index,
                                "size": len(f.payload),
                                "data": base64.b64encode(f.payload).decode()},
                               separators=(",", ":")).encode()
        with self._lock:
            if self._closed:
                return
            self._w.add_message(self._sample, log_time=f.arrived_ns, data=data,
                                publish_time=f.sent_ns or f.arrived_ns, sequence=self._seq)
            if pdata is not None:
                self._w.add_message(self._payload, log_time=f.arrived_ns, data=pdata,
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
    for _, doc in timed_samples(path):
        yield doc


def timed_samples(path: str | Path, status: Any = None,
                  metadata: dict[str, dict] | None = None) -> Iterator[tuple[int, dict]]:
    """(arrival time ns, document) of every recorded sample, in file order (a delayed sample
    is written when it is sent, so this is not arrival order)."""
    from agentcomm.record.reader import messages
    for m in messages(path, {TOPIC_SAMPLE}, status=status, metadata=metadata):
        yield m.log_time, m.json()


def payloads(path: str | Path) -> Iterator[tuple[dict[str, Any], bytes]]:
    """(document, exact payload bytes) of every recorded payload (``--record-payload``)."""
    from agentcomm.record.reader import messages
    for m in messages(path, {TOPIC_PAYLOAD}):
        if m.encoding == "json":
            doc = m.json()
            yield doc, base64.b64decode(doc["data"])
        else:                    # recordings made before the payload channel became JSON
            yield {}, m.data


def _pcts(values: list[float], which: tuple[str, ...] = ("p50", "p95", "p99")
          ) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    out = {k: round(float(np.percentile(v, float(k[1:]))), 3) for k in which}
    out["max"] = round(float(v.max()), 3)
    return out


def _bursts(lost_by_index: dict[int, bool]) -> dict[str, float]:
    """Runs of consecutive dropped samples, in the key's stream order (index)."""
    runs, cur = [], 0
    for i in sorted(lost_by_index):
        if lost_by_index[i]:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    if cur:
        runs.append(cur)
    return {"count": len(runs), "mean": round(sum(runs) / len(runs), 3) if runs else 0.0,
            "max": max(runs, default=0)}


def _lateness(values: list[float]) -> dict[str, Any]:
    """The fidelity monitor's account of forwarded samples' lateness (ms)."""
    meter = LatenessMeter(tolerance_ms=LATE_MS)
    for v in values:
        meter.late_by(v)
    return {"tolerance_ms": LATE_MS, "events": meter.events, "late": meter.late,
            "max_lateness_ms": round(meter.max_lateness_ms, 3) if values else 0.0,
            "lateness_ms": _pcts(values, ("p50", "p99")), "flagged": meter.late > 0}


def key_stats(path: str | Path, docs: list[tuple[int, dict]] | None = None
              ) -> list[dict[str, Any]]:
    """Per (direction, key): samples seen (``sent`` into the bridge), delivered, delayed
    (delivered after a delay > 0), dropped by reason, unsent, bytes and sizes, delay
    percentiles (intended = planned, and measured; ms), lateness of the forwarding (actual -
    intended) with the count of late samples, and runs of consecutive drops."""
    acc: dict[tuple[str, str], dict[str, Any]] = {}
    for _, s in (docs if docs is not None else timed_samples(path)):
        a = acc.setdefault((s["direction"], s["key"]), {
            "direction": s["direction"], "key": s["key"], "sent": 0, "delivered": 0,
            "delayed": 0, "dropped": {}, "unsent": 0, "bytes": 0, "_sizes": [],
            "_planned": [], "_measured": [], "_late": [], "_lost": {}, "_groups": set()})
        a["sent"] += 1
        a["bytes"] += s["size"]
        a["_sizes"].append(s["size"])
        a["_groups"].update(s.get("groups", ()))
        decision = s["decision"]
        if decision == "delivered":
            a["delivered"] += 1
            a["delayed"] += s["delay_ms"] > 0
            a["_planned"].append(s["delay_ms"])
            if s.get("measured_ms") is not None:
                a["_measured"].append(s["measured_ms"])
                a["_late"].append(s.get("lateness_ms", s["measured_ms"] - s["delay_ms"]))
        elif decision == UNSENT:
            a["unsent"] += 1
        else:
            a["dropped"][decision] = a["dropped"].get(decision, 0) + 1
        a["_lost"][s["index"]] = decision not in ("delivered", UNSENT)
    out = []
    for a in sorted(acc.values(), key=lambda r: (r["direction"], r["key"])):
        sizes = a.pop("_sizes")
        a["size"] = {"mean": round(sum(sizes) / len(sizes), 1), "max": max(sizes)}
        a["groups"] = sorted(a.pop("_groups"))
        a["planned_ms"] = _pcts(a.pop("_planned"))
        a["measured_ms"] = _pcts(a.pop("_measured"))
        late = a.pop("_late")
        a["timing"] = _lateness(late)
        a["late"] = a["timing"]["late"]
        a["loss_bursts"] = _bursts(a.pop("_lost"))
        out.append(a)
    return out


def report(path: str | Path) -> dict[str, Any]:
    """Everything ``info``/``analyze`` print about a bridge recording, as one document."""
    from agentcomm.record.reader import ScanStatus
    status = ScanStatus()
    meta: dict[str, dict] = {}
    docs = list(timed_samples(path, status=status, metadata=meta))
    keys = key_stats(path, docs)
    lateness = [s["lateness_ms"] for _, s in docs if "lateness_ms" in s]
    run = {k: _maybe_json(v) for k, v in meta.get(S.RUN_METADATA, {}).items()}
    summary = {k: _maybe_json(v) for k, v in meta.get(BRIDGE_METADATA + ".summary",
                                                      {}).items()}
    times = [t for t, _ in docs]
    totals = {k: sum(r[k] for r in keys) for k in ("sent", "delivered", "delayed", "unsent",
                                                    "bytes")}
    totals["dropped"] = sum(sum(r["dropped"].values()) for r in keys)
    return {"file": str(path), "mode": "bridge", "state": status.state,
            "finished": status.stopped is None,
            "duration_s": round((max(times) - min(times)) / 1e9, 3) if times else 0.0,
            "start_ns": min(times, default=0), "samples": len(docs), "totals": totals,
            "groups": run.get("groups", []), "seed": run.get("seed"),
            "keys": keys, "fidelity": _lateness(lateness), "counters": summary}


def _maybe_json(v: str) -> Any:
    try:
        return json.loads(v)
    except (TypeError, ValueError):
        return v


def timing_line(fid: dict[str, Any]) -> str:
    """One line on the bridge's own timing (the fidelity monitor, as ``up`` prints it)."""
    if not fid["events"]:
        return "timing: nothing was forwarded"
    p = fid["lateness_ms"] or {}
    if not fid["late"]:
        return (f"timing ok: {fid['events']} forwarded, lateness p50 {p.get('p50', 0):.2f} ms, "
                f"p99 {p.get('p99', 0):.2f} ms, max {fid['max_lateness_ms']:.1f} ms")
    return (f"timing NOT ok: {fid['late']} of {fid['events']} forwarded samples more than "
            f"{fid['tolerance_ms']:g} ms after their intended time (lateness p99 "
            f"{p.get('p99', 0):.1f} ms, max {fid['max_lateness_ms']:.0f} ms): the host, not "
            "the channel, delayed them")
