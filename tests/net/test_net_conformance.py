"""Conformance: the networked lockstep run (every role its own process over Zenoh) gives the
same per-episode results as ``agentcomm bench`` with the same settings."""

from __future__ import annotations

import json

import pytest

from agentcomm.bench.conditions import ALL_METHODS, ALL_TASKS, BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]

#: One non-zero severity of every dimension; flags as given to both commands.
DIMENSIONS = {
    "latency": ["--latency-ms", "120"],
    "loss": ["--loss", "0.4"],
    "bandwidth": ["--bandwidth", "0.6"],
    "async": ["--async-steps", "3"],
    "stale": ["--stale-steps", "4"],
    "conflict": ["--conflict", "0.2"],
}
# Gilbert-Elliott and bit-budget variants run through the wire messages of every role in
# test_net_lockstep.py (in one process); here one process-level run each covers them.
CHANNEL = {
    "latency": ChannelSettings(latency_ms=120.0),
    "loss": ChannelSettings(loss=0.4),
    "bandwidth": ChannelSettings(bandwidth=0.6),
    "async": ChannelSettings(async_steps=3),
    "stale": ChannelSettings(stale_steps=4),
    "conflict": ChannelSettings(conflict=0.2),
}


@pytest.mark.parametrize("dim", list(DIMENSIONS))
def test_every_task_and_method_equals_bench(dim: str, no_orphans) -> None:
    from net_helpers import agentcomm_up

    seed = 42 + 2 * list(DIMENSIONS).index(dim)  # two seeds, different per dimension
    _, doc, _ = agentcomm_up("--task", "all", "--method", "all", *DIMENSIONS[dim],
                             "--episodes", "2", "--seed", str(seed), "--concurrency", "30",
                             "--no-record")
    ref = BenchSettings(tasks=ALL_TASKS, methods=ALL_METHODS, channel=CHANNEL[dim],
                        episodes=2, seed=seed)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["settings"] == expected["settings"]
    assert len(doc["episodes"]) == len(expected["episodes"]) == 60
    for got, want in zip(doc["episodes"], expected["episodes"], strict=True):
        assert got == want
    assert doc["summary"] == expected["summary"]
    roles = sorted(p["role"] for p in doc["processes"])
    assert roles == ["agent"] * 4 + ["coordinator", "env", "proxy"]
    assert all(isinstance(p["pid"], int) for p in doc["processes"])
    assert doc["seconds"] > 0  # the environment's own time for the episodes


@pytest.mark.parametrize("flags,channel", [
    (["--loss", "0.6", "--burst", "0.9", "--async-steps", "2"],
     ChannelSettings(loss=0.6, burst=0.9, async_steps=2)),
    (["--budget", "1.0", "--loss", "0.2", "--stale-steps", "3"],
     ChannelSettings(budget=1.0, loss=0.2, stale_steps=3)),
    # shared-medium contention (issue 14): collisions depend on every copy of a step
    (["--contention", "aloha", "--slots", "6", "--loss", "0.1"],
     ChannelSettings(contention="aloha", slots=6, loss=0.1)),
    (["--contention", "csma", "--slots", "4", "--csma-a", "0.1"],
     ChannelSettings(contention="csma", slots=4, csma_a=0.1)),
])
def test_concurrency_seeds_and_joint_impairments(flags, channel, no_orphans) -> None:
    """Several seeds, joint impairments (Gilbert-Elliott, bit budget), many episodes in
    flight: identical to the in-process run."""
    from net_helpers import agentcomm_up

    _, doc, _ = agentcomm_up("--task", "nav", "--task", "cp", "--method", "resilient",
                             "--method", "compressed", *flags, "--episodes", "3",
                             "--seed", "7", "--concurrency", "12", "--no-record")
    ref = BenchSettings(tasks=("nav", "cp"), methods=("resilient", "compressed"),
                        channel=channel, episodes=3, seed=7)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["episodes"] == expected["episodes"]


def test_recording_proxy_gives_the_same_results(tmp_path, no_orphans) -> None:
    """The proxy with the MCAP recorder attached (observer hook) changes nothing."""
    pytest.importorskip("agentcomm.record", reason="recording needs agentcomm.record")
    from net_helpers import agentcomm_up

    path = tmp_path / "run.mcap"
    _, doc, _ = agentcomm_up("--task", "search", "--method", "event", "--loss", "0.3",
                             "--episodes", "2", "--concurrency", "4", "--record", str(path))
    ref = BenchSettings(tasks=("search",), methods=("event",),
                        channel=ChannelSettings(loss=0.3), episodes=2)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["episodes"] == expected["episodes"]
    assert path.exists() and path.stat().st_size > 1000


def test_sweep_through_the_processes(no_orphans) -> None:
    """``up --sweep``: the 11 severities of a dimension, as ``bench --sweep``."""
    from net_helpers import agentcomm_up

    _, doc, _ = agentcomm_up("--task", "cp", "--method", "resilient", "--sweep", "stale",
                             "--episodes", "1", "--concurrency", "11", "--no-record")
    ref = BenchSettings(tasks=("cp",), methods=("resilient",), sweep=("stale",), episodes=1)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert len(doc["episodes"]) == 11
    assert doc["episodes"] == expected["episodes"]
    assert doc["summary"] == expected["summary"]


def test_other_numbers_of_agents(no_orphans) -> None:
    """--agents N starts N agent processes; results still equal bench."""
    from net_helpers import agentcomm_up

    _, doc, _ = agentcomm_up("--task", "cp", "--task", "nav", "--agents", "6", "--method",
                             "resilient", "--loss", "0.3", "--episodes", "1",
                             "--concurrency", "4", "--no-record")
    ref = BenchSettings(tasks=("cp", "nav"), methods=("resilient",), n_agents=6,
                        channel=ChannelSettings(loss=0.3), episodes=1)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["episodes"] == expected["episodes"]
    assert sum(p["role"] == "agent" for p in doc["processes"]) == 6
