"""``agentcomm replay --play``: re-publish the recorded deliveries on Zenoh with recorded timing.

What is published is exactly what the proxy published on ``rx/<receiver>`` (the raw wire bytes
kept on the ``/agentcomm/wire/rx/...`` channels, END_OF_STEP markers included), spaced as their
``log_time`` says, divided by ``rate``.  ``run`` re-targets the keys to another run namespace
(``agentcomm/<run>/rx/...``) so a live receiver can listen to a recorded run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from agentcomm.record import schemas as S
from agentcomm.record.reader import messages

#: How long to wait for a subscriber to match before publishing anyway (DESIGN.md: a put
#: right after a remote declare can be lost, so gate on matching status, not on a sleep).
MATCH_WAIT_S = 3.0


class PlayError(RuntimeError):
    pass


def _retarget(key: str, run: str | None) -> str:
    if run is None:
        return key
    parts = key.split("/")
    if len(parts) >= 3 and parts[0] == "agentcomm":
        parts[1] = run
        return "/".join(parts)
    return f"agentcomm/{run}/" + key.lstrip("/")


def deliveries(path: str | Path, start_offset: float = 0.0) -> list[tuple[int, str, bytes]]:
    """(log_time, key, bytes) of every recorded rx message, in time order."""
    rows = []
    for m in messages(path):
        if m.topic.startswith(S.WIRE_PREFIX + "rx/"):
            key = m.channel_metadata.get("key") or ("agentcomm/replay/" + m.topic[len(
                S.WIRE_PREFIX):])
            rows.append((m.log_time, key, m.raw))
    rows.sort(key=lambda r: r[0])
    if rows and start_offset > 0:
        t0 = rows[0][0] + int(start_offset * 1e9)
        rows = [r for r in rows if r[0] >= t0]
    return rows


def play(path: str | Path, *, rate: float = 1.0, loop: bool = False, start_offset: float = 0.0,
         run: str | None = None, connect: list[str] | None = None,
         listen: list[str] | None = None, loops: int | None = None,
         progress: Callable[[str], None] | None = None) -> int:
    """Publish; returns the number of messages put.  ``loops`` bounds ``loop`` (tests)."""
    from agentcomm.transport.session import NetError, block_publisher, endpoints, open_session

    rows = deliveries(path, start_offset)
    if not rows:
        raise PlayError(f"{path} holds no recorded deliveries (raw rx wire bytes on "
                        f"{S.WIRE_PREFIX}rx/...): it was recorded with raw bytes off, or "
                        "--start-offset skips them all")
    try:
        session = open_session(endpoints(listen, connect))
    except NetError as exc:
        raise PlayError(str(exc)) from None
    n = 0
    try:
        pubs = {}
        for _, key, _ in rows:
            k = _retarget(key, run)
            if k not in pubs:
                pubs[k] = block_publisher(session, k)
        deadline = time.monotonic() + MATCH_WAIT_S
        while time.monotonic() < deadline and not any(
                p.matching_status.matching for p in pubs.values()):
            time.sleep(0.02)
        if progress:
            matched = sum(p.matching_status.matching for p in pubs.values())
            progress(f"publishing {len(rows):,} deliveries on {len(pubs)} keys "
                     f"({matched} with subscribers) at rate {rate:g}")
        t0 = rows[0][0]
        done = 0
        while True:
            start = time.monotonic()
            for log_time, key, data in rows:
                due = start + (log_time - t0) / 1e9 / rate
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                pubs[_retarget(key, run)].put(data)
                n += 1
            done += 1
            if not loop or (loops is not None and done >= loops):
                break
        for p in pubs.values():
            p.undeclare()
    finally:
        session.close()
    return n
