"""Conformance (issue 17): ``agentcomm up --policy`` gives the same per-episode results as
``agentcomm bench --policy``: the policy named in the episode spec acts in the agent processes,
message ages included."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]
SUPPORT = Path(__file__).resolve().parents[1] / "support"


@pytest.mark.parametrize("policy", ["fixture_policies:TowardOrStay",
                                    "fixture_policies:StaleAware"])
def test_up_with_a_policy_equals_bench_with_it(policy, monkeypatch, no_orphans) -> None:
    from net_helpers import agentcomm_up

    # The agent processes import the policy's module by name, as a user's would be.
    monkeypatch.setenv("PYTHONPATH", f"{SUPPORT}:{Path(__file__).resolve().parents[2]}")
    _, doc, _ = agentcomm_up("--task", "nav", "--task", "cp", "--method", "resilient",
                             "--loss", "0.4", "--latency-ms", "80", "--episodes", "2",
                             "--concurrency", "4", "--policy", policy, "--no-record")
    ref = BenchSettings(tasks=("nav", "cp"), methods=("resilient",),
                        channel=ChannelSettings(loss=0.4, latency_ms=80.0), episodes=2,
                        policy=policy)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["settings"] == expected["settings"]
    assert doc["episodes"] == expected["episodes"]
    scripted = run_bench(BenchSettings(**{**ref.__dict__, "policy": "scripted"}))
    assert [r["performance"] for r in doc["episodes"]] != \
        [r.performance for r in scripted.episodes]
