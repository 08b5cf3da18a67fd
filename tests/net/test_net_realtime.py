"""The realtime clock through the processes: every impairment at once completes, with the
load of lockstep.

That realtime hands what lockstep hands is shown in virtual time
(tests/test_protocol_realtime.py).  What depends on the wall clock (the one-way delay through
the proxy against --latency-ms, realtime scores against lockstep's) is measured, not asserted:
benchmarks/realtime_latency.py (a loaded host makes any such bound flaky).
"""

from __future__ import annotations

import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]


def test_realtime_with_every_dimension_runs(no_orphans) -> None:
    """Every impairment at once under the realtime clock (timers, stale repeats, conflicting
    evidence, truncation): the run completes and the load equals lockstep's (the same copies
    are sent; only their timing is real)."""
    from net_helpers import agentcomm_up

    flags = ["--latency-ms", "60", "--loss", "0.2", "--bandwidth", "0.5", "--async-steps", "1",
             "--stale-steps", "2", "--conflict", "0.1"]
    _, doc, _ = agentcomm_up("--task", "cp", "--task", "search", "--method", "resilient",
                             *flags, "--episodes", "2", "--concurrency", "4",
                             "--clock", "realtime", "--no-record")
    ref = run_bench(BenchSettings(tasks=("cp", "search"), methods=("resilient",),
                                  channel=ChannelSettings(latency_ms=60.0, loss=0.2,
                                                          bandwidth=0.5, async_steps=1,
                                                          stale_steps=2, conflict=0.1),
                                  episodes=2))
    assert len(doc["episodes"]) == len(ref.episodes) == 8
    for got, want in zip(doc["episodes"], ref.episodes, strict=True):
        assert got["condition"] == want.condition and got["seed"] == want.seed
        assert got["messages_per_step"] == want.messages_per_step
        assert got["payload_bits_per_step"] == want.payload_bits_per_step
        assert 0.0 <= got["performance"] <= 100.0
