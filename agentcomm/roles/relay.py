"""The bridge process: two Zenoh sides, the relay's decisions, the recorder, until stopped.

``agentcomm bridge`` runs :func:`run` in its own process.  It returns when ``duration_s``
passes, on SIGINT/SIGTERM, or when ``stop`` is set; what is still in flight is delivered for up
to one second more, then the sessions and the recording are closed (a recording is never left
unfinished by a normal stop).  A line ``bridge ready`` is logged (and ``ready`` is called) once
every subscriber, queryable and liveliness subscriber is declared.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from agentcomm.protocol.relay import A_TO_B, B_TO_A, Relay, RuleGroup
from agentcomm.transport.link import BridgeLink, Side, keyexpr_matches

log = logging.getLogger(__name__)

#: How long in-flight samples may still be delivered after a stop.
DRAIN_S = 1.0


@dataclass(frozen=True)
class BridgeConfig:
    """Everything one bridge run needs (built by the command line from its flags)."""

    side_a: Side
    side_b: Side
    keyexprs: tuple[str, ...] = ("**",)
    directions: tuple[str, ...] = (A_TO_B, B_TO_A)
    groups: tuple[RuleGroup, ...] = ()
    seed: int = 0
    unmatched: str = "pass"
    record_payload: bool = False       # keep payload bytes for the recorder
    duration_s: float = 0.0            # 0: until stopped
    queries: bool = True
    liveliness: bool = True


class Observer(Protocol):
    """What sees every sample (the recorder, record/bridge.py, injected by the command)."""

    def on_forward(self, forwarded: Any) -> None: ...

    def close(self, summary: dict[str, Any] | None = None) -> None: ...


def run(cfg: BridgeConfig, stop: threading.Event | None = None,
        ready: Callable[[], None] | None = None,
        recorder: Observer | None = None) -> dict[str, Any]:
    """Run one bridge; returns its counters (samples forwarded and dropped, queries, ...).
    ``recorder`` is closed with the counters when the bridge stops."""
    stop = stop or threading.Event()
    relay = Relay(cfg.groups, cfg.seed, keyexpr_matches, time.monotonic, cfg.unmatched)
    old = _install_signals(stop)
    link = None
    started = time.monotonic()
    try:
        link = BridgeLink(cfg.side_a, cfg.side_b, cfg.keyexprs, relay,
                          directions=cfg.directions, queries=cfg.queries,
                          liveliness=cfg.liveliness,
                          on_forward=recorder.on_forward if recorder else None,
                          keep_payload=cfg.record_payload)
        log.info("bridge ready: %d key expression(s), %d rule group(s), %s",
                 len(cfg.keyexprs), len(cfg.groups), "+".join(cfg.directions))
        if ready is not None:
            ready()
        while not stop.is_set():
            left = (cfg.duration_s - (time.monotonic() - started)) if cfg.duration_s else 0.5
            if cfg.duration_s and left <= 0:
                break
            stop.wait(min(0.5, left))
    finally:
        counts = dict(link.counts) if link is not None else {}
        if link is not None:
            link.close(DRAIN_S)
            counts = dict(link.counts)
            counts["late"] = link.timing.late          # the fidelity monitor (issue 11's)
            counts["max_lateness_ms"] = round(link.timing.max_lateness_ms, 3)
        counts["seconds"] = round(time.monotonic() - started, 3)
        if recorder is not None:
            recorder.close(counts)
        _restore_signals(old)
    return counts


def _install_signals(stop: threading.Event) -> dict[int, Any]:
    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, lambda *_: stop.set())
    return old


def _restore_signals(old: dict[int, Any]) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


def directions_of(flag: str) -> Sequence[str]:
    return {"both": (A_TO_B, B_TO_A), "a-to-b": (A_TO_B,), "b-to-a": (B_TO_A,)}[flag]
