"""Realtime conformance (issue 11): with timing the realtime clock can hold exactly (latency
and async in whole steps, a generous --step-ms), ``--clock realtime`` gives the lockstep
results episode for episode; an episode may differ only if the fidelity monitor flagged it
(the host, not the channel, changed it), which a loaded host may cause."""

from __future__ import annotations

import pytest
from net_helpers import agentcomm_up

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net]

COLUMNS = ("condition", "episode", "seed", "performance", "messages_per_step",
           "payload_bits_per_step", "wire_bytes_per_step", "sent_fraction")


def _realtime_against_lockstep(args: tuple[str, ...], channel: ChannelSettings) -> dict:
    """``up --clock realtime`` of NAV/full, 3 episodes, against bench's lockstep run: every
    episode that differs must be one the run flagged for timing.  Returns up's document."""
    _, doc, _ = agentcomm_up("--task", "nav", "--method", "full", *args, "--episodes", "3",
                             "--concurrency", "6", "--clock", "realtime", "--no-record")
    ref = run_bench(BenchSettings(tasks=("nav",), methods=("full",), episodes=3,
                                  channel=channel))
    assert len(doc["episodes"]) == len(ref.episodes) == 6
    differing, flagged = [], []
    for i, (rt, ls) in enumerate(zip(doc["episodes"], ref.episodes, strict=True)):
        if rt["timing_flagged"]:
            flagged.append(i)
        if any(rt[k] != getattr(ls, k) for k in COLUMNS):
            differing.append(i)
    print(f"realtime vs lockstep: differing {differing}, flagged {flagged}")
    assert set(differing) <= set(flagged), (differing, flagged)
    assert doc["fidelity_ok"] == (not flagged)
    return doc


def test_realtime_equals_lockstep_or_is_flagged(no_orphans) -> None:
    _realtime_against_lockstep(
        ("--latency-ms", "200", "--async-steps", "1", "--step-ms", "100"),
        ChannelSettings(latency_ms=200.0, async_steps=1, step_ms=100.0))


def test_realtime_duplicates_and_bit_errors_equal_lockstep_or_are_flagged(no_orphans) -> None:
    """--duplicate and --ber under the realtime clock (issue 13: its per-copy path hands
    second instances and flips payload bits): lockstep's results, or flagged."""
    # With this loss, each model changes the scores of the impaired episodes (a proxy that
    # ignored duplicates or bit errors would differ from lockstep here).
    _realtime_against_lockstep(
        ("--latency-ms", "100", "--loss", "0.6", "--duplicate", "0.5", "--ber", "2e-4",
         "--step-ms", "100"),
        ChannelSettings(latency_ms=100.0, loss=0.6, duplicate=0.5, ber=2e-4, step_ms=100.0))
