"""Conformance of the channel models beyond the six dimensions (netem loss and delay, bit
errors, rate-limited links, Mahimahi traces, schedules, the per-message D6 and persistence
readings): networked lockstep ``up`` equals ``bench``, episode for episode.  The proxy runs
the same :class:`~agentcomm.channel.Channel`, so the models apply on the wire."""

from __future__ import annotations

import json

import pytest

from agentcomm.api import channel_settings
from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench

pytestmark = [pytest.mark.net, pytest.mark.slow]


def _flags(values: dict) -> list[str]:
    out = []
    for k, v in values.items():
        out += ["--" + k.replace("_", "-"), str(v)]
    return out


def _conform(values: dict, tasks=("nav", "cp"), methods=("full", "resilient")) -> None:
    from net_helpers import agentcomm_up

    args = [a for t in tasks for a in ("--task", t)] + [a for m in methods
                                                        for a in ("--method", m)]
    _, doc, _ = agentcomm_up(*args, *_flags(values), "--episodes", "2", "--seed", "11",
                             "--concurrency", "8", "--no-record")
    ref = BenchSettings(tasks=tasks, methods=methods, channel=channel_settings(**values),
                        episodes=2, seed=11)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["settings"] == expected["settings"]
    assert doc["episodes"] == expected["episodes"]
    # the models did something: the impaired condition differs from the clean reference
    perf = {(r["condition"] == "clean", r["method"], r["task"], r["episode"]): r["performance"]
            for r in doc["episodes"]}
    assert any(perf[(True, m, t, e)] != perf[(False, m, t, e)]
               for (clean, m, t, e) in perf if not clean)


def test_netem_loss_and_delay(no_orphans) -> None:
    _conform({"gemodel": "0.1,0.3,0.9,0.02", "latency_ms": 80.0, "jitter_ms": 60.0,
              "jitter_dist": "paretonormal", "jitter_corr": 0.5, "reorder": 0.1,
              "duplicate": 0.2})


def test_four_state_bit_errors_and_per_message_conflict(no_orphans) -> None:
    _conform({"loss_state": "0.1,0.4,0.2,0.5,0.02", "ber": 2e-4, "conflict": 0.2,
              "conflict_mode": "message", "stale_steps": 2})


def test_queue_trace_schedule_and_persistence(tmp_path, no_orphans) -> None:
    down = tmp_path / "cell.down"
    # 4 opportunities in every 10 ms but none from 400 to 800 ms: an outage the queue absorbs
    down.write_text("\n".join(str(ms) for ms in range(1, 1201) if ms % 10 < 4
                              and not 400 <= ms < 800) + "\n")
    sched = tmp_path / "ramp.toml"
    sched.write_text("[[change]]\nfrom = 5\nto = 15\nlatency_ms = [0, 200]\n\n"
                     "[[change]]\nfrom = 30\nto = 34\nloss = 1.0\n")
    _conform({"loss": 0.4, "burst": 0.9, "burst_reading": "persistence", "rate_bps": 3e5,
              "queue_bytes": 8000, "trace_down": down, "trace_start": "random",
              "link_share": "sender", "schedule": sched},
             tasks=("nav", "search"))
