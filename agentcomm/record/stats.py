"""What ``agentcomm info`` reports about a recording, as one JSON-ready dict."""

from __future__ import annotations

from collections import defaultdict
from datetime import datetime, timezone
from typing import Any

import numpy as np

from agentcomm.record.reader import Recording
from agentcomm.settings import ChannelSettings

PERCENTILES = (50, 90, 99)
DROP_REASONS = ("loss", "bandwidth", "budget", "corrupt", "queue")


def _iso(ns: int | None) -> str | None:
    if ns is None:
        return None
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")


def _condition(start: dict[str, Any] | None) -> str:
    if not start or "channel" not in start:
        return "?"
    return ChannelSettings.from_dict(start["channel"]).label()


def link_stats(rec: Recording) -> dict[str, dict[str, Any]]:
    links: dict[str, dict[str, Any]] = defaultdict(lambda: {
        "sent": 0, "in_flight": 0, **{f"dropped_{r}": 0 for r in DROP_REASONS},
        "truncated": 0, "delivered": 0, "stale": 0, "discarded": 0, "corrupted": 0,
        "corrupted_elements": 0})
    delays: dict[str, list[int]] = defaultdict(list)
    step_ms: dict[str, float] = {}
    for ep in rec.episodes.values():
        ms = float((ep.start or {}).get("channel", {}).get("step_ms", 40.0))
        for x in ep.tx:
            s = links[x["link"]]
            s["sent"] += 1
            if x["event"] == "sent":
                s["in_flight"] += 1
                delays[x["link"]].append(x["delay"])
                step_ms.setdefault(x["link"], ms)
            elif x["reason"] in DROP_REASONS:
                s[f"dropped_{x['reason']}"] += 1
            if "truncated" in x.get("flags", ()):
                s["truncated"] += 1
        for x in ep.rx:
            s = links[x["link"]]
            if x["event"] in ("delivered", "stale"):
                s[x["event"]] += 1
            s["discarded"] += x.get("discarded", 0)
            if x.get("corrupted", 0):
                s["corrupted"] += 1
                s["corrupted_elements"] += x["corrupted"]
    out = {}
    for name in sorted(links, key=_link_order):
        s = dict(links[name])
        d = np.asarray(delays.get(name, []), dtype=np.float64)
        s["delay_steps"] = ({f"p{p}": float(np.percentile(d, p)) for p in PERCENTILES}
                            | {"max": float(d.max()), "mean": float(d.mean())}) if d.size else {}
        s["step_ms"] = step_ms.get(name, 40.0)
        dropped = sum(s[f"dropped_{r}"] for r in DROP_REASONS)
        s["drop_fraction"] = dropped / s["sent"] if s["sent"] else 0.0
        out[name] = s
    return out


def _link_order(name: str) -> tuple:
    def key(node: str):
        return (0, int(node[5:]), "") if node.startswith("agent") and node[5:].isdigit() \
            else (1, 0, node)
    s, _, r = name.partition(":")
    return key(s) + key(r)


def episodes_table(rec: Recording) -> list[dict[str, Any]]:
    rows = []
    for eid, ep in rec.episodes.items():
        st = ep.start or {}
        steps = max([x["step"] for x in ep.tx + ep.rx + ep.truth if "step" in x], default=-1) + 1
        rows.append({
            "episode": eid, "seed": st.get("seed"),
            "task": (st.get("task") or {}).get("name"),
            "method": (st.get("method") or {}).get("name"),
            "condition": _condition(st), "steps": steps,
            "finished": ep.end is not None and bool((ep.end or {}).get("scores")),
            "scores": (ep.end or {}).get("scores", {}), "load": (ep.end or {}).get("load", {}),
            "timing": _timing(ep.end),
            "start": _iso(ep.first_ns), "end": _iso(ep.last_ns)})
    return rows


TIMING_KEYS = ("late_copies", "late_actions", "overrun_steps", "max_lateness_ms",
               "timing_flagged")


def _timing(end: dict[str, Any] | None) -> dict[str, Any]:
    """A realtime episode's timing fidelity (issue 11), from its recorded result row."""
    result = (end or {}).get("result") or {}
    return {k: result[k] for k in TIMING_KEYS if k in result}


def fidelity(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """How many recorded episodes the timing monitor flagged (realtime runs)."""
    timed = [e["timing"] for e in episodes if e["timing"]]
    return {"episodes": len(timed),
            "flagged": sum(bool(t.get("timing_flagged")) for t in timed),
            "late_copies": sum(int(t.get("late_copies", 0)) for t in timed),
            "max_lateness_ms": max((float(t.get("max_lateness_ms", 0.0)) for t in timed),
                                   default=0.0)}


def summary(rec: Recording) -> dict[str, Any]:
    st = rec.status
    conditions: dict[tuple, int] = defaultdict(int)
    for ep in rec.episodes.values():
        s = ep.start or {}
        conditions[((s.get("task") or {}).get("name"), (s.get("method") or {}).get("name"),
                    _condition(s))] += 1
    duration = (rec.end_ns - rec.start_ns) / 1e9 if rec.start_ns is not None else 0.0
    return {
        "file": str(rec.path), "size_bytes": st.size, "finished": st.finished,
        "state": st.state, "stopped": st.stopped,
        "lost": [[x.start, x.end, x.why] for x in st.lost],
        "chunks": st.chunks, "messages": st.messages,
        "start": _iso(rec.start_ns), "end": _iso(rec.end_ns), "duration_s": duration,
        "run": rec.run,
        "conditions": [{"task": t, "method": m, "condition": c, "episodes": n}
                       for (t, m, c), n in conditions.items()],
        "channels": dict(sorted(rec.topic_counts.items())),
        "links": link_stats(rec),
        "episodes": (eps := episodes_table(rec)),
        "fidelity": fidelity(eps),
    }
