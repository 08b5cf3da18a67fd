"""Bridge recordings made without a network, for the recording tests: the real rule
(protocol/relay.py, virtual clock) decides every sample, the real recorder (record/bridge.py)
writes it; only the forwarding times are given (intended time + a chosen lateness), since no
Zenoh session sends anything.  Networked recordings are made in tests/net/test_bridge.py."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from agentcomm.protocol.relay import A_TO_B, Relay, RuleGroup
from agentcomm.record.bridge import BridgeRecorder
from agentcomm.transport.link import Forwarded, keyexpr_matches

T0_NS = 1_700_000_000_000_000_000


def make(path: Path, groups: Sequence[RuleGroup], streams: dict[str, int], *,
         seed: int = 3, interval_ms: float = 10.0, size: int = 100, payload: bool = False,
         lateness_ms: Callable[[str, int], float] = lambda key, i: 0.0,
         unsent_after_ms: float | None = None) -> Path:
    """Samples of every key in ``streams`` (key -> count), interleaved, one per
    ``interval_ms``, A->B.  A delivered sample is sent ``lateness_ms(key, i)`` after its
    intended time; with ``unsent_after_ms`` the bridge "stops" then, and samples due later
    are recorded as unsent."""
    now = [0.0]
    relay = Relay(groups, seed, keyexpr_matches, lambda: now[0])
    meta = {"side_a": "tcp/127.0.0.1:1", "side_b": "tcp/127.0.0.1:2", "keys": ["**"],
            "directions": [A_TO_B], "seed": seed, "unmatched": "pass",
            "groups": [{"keyexpr": g.keyexpr, "channel": g.channel.to_dict()} for g in groups]}
    rec = BridgeRecorder(path, meta, payload=payload)
    order = [(key, i) for i in range(max(streams.values())) for key in streams
             if i < streams[key]]
    pending = []
    for n, (key, i) in enumerate(order):
        now[0] = n * interval_ms / 1000.0
        arrived = T0_NS + int(n * interval_ms * 1e6)
        body = i.to_bytes(8, "little") + bytes(size - 8)
        d = relay.decide(A_TO_B, key, size)
        if not d.delivered:
            rec.on_forward(Forwarded(d, "put", "application/x-test", arrived, None, body))
            continue
        due = arrived + d.delay_ms * 1e6
        sent = int(due + lateness_ms(key, i) * 1e6)
        if unsent_after_ms is not None and due > T0_NS + unsent_after_ms * 1e6:
            sent = None
        pending.append((sent if sent is not None else 1 << 62, d, arrived, sent, body))
    for _, d, arrived, sent, body in sorted(pending, key=lambda p: p[0]):  # send order
        rec.on_forward(Forwarded(d, "put", "application/x-test", arrived, sent, body))
    rec.close({"forwarded": sum(p[3] is not None for p in pending)})
    return path
