"""``info``, ``inspect`` and ``analyze`` on bridge recordings (issue 18), made without a network
by the real rule and recorder (tests/support/bridge_recordings.py): every number asserted is
recomputed from the rule (protocol/relay.py's decisions_for) or from the lateness the test
chose.  A recording of real Zenoh traffic is analysed in tests/net/test_bridge.py."""

from __future__ import annotations

import json
import time

import pytest
from bridge_recordings import make
from foxglove_check import check_file
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.protocol.fidelity import LatenessMeter
from agentcomm.protocol.relay import A_TO_B, RuleGroup, decisions_for
from agentcomm.record.bridge import LATE_MS, TOPIC_PAYLOAD, TOPIC_SAMPLE, payloads, samples
from agentcomm.settings import ChannelSettings as C
from agentcomm.transport.link import keyexpr_matches

runner = CliRunner()
GROUPS = [RuleGroup("robot1/**", C(loss=0.3, burst=0.9)),
          RuleGroup("lost/**", C(loss=1.0)),
          RuleGroup("slow/**", C(latency_ms=50.0))]
STREAMS = {"robot1/odom": 400, "lost/x": 60, "slow/y": 100, "free/z": 80}


def _late(key: str, i: int) -> float:
    """The chosen forwarding lateness: every 10th slow/y sample 25 ms late, the rest 0.5 ms."""
    return 25.0 if key == "slow/y" and i % 10 == 3 else 0.5


@pytest.fixture(scope="module")
def bridge_rec(tmp_path_factory):
    return make(tmp_path_factory.mktemp("bridge") / "b.mcap", GROUPS, STREAMS, payload=True,
                lateness_ms=_late)


def _json(*args: str) -> dict:
    res = runner.invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _keys(doc: dict) -> dict:
    return {k["key"]: k for k in doc["keys"]}


def test_info_counts_per_key_are_the_rules(bridge_rec):
    doc = _json("info", str(bridge_rec), "--json")
    assert doc["mode"] == "bridge" and doc["samples"] == sum(STREAMS.values())
    k = _keys(doc)
    lost = k["lost/x"]
    assert (lost["sent"], lost["delivered"], lost["dropped"]) == (60, 0, {"loss": 60})
    assert lost["measured_ms"] is None and lost["loss_bursts"] == {"count": 1, "mean": 60.0,
                                                                   "max": 60}
    slow = k["slow/y"]
    assert (slow["delivered"], slow["delayed"], slow["dropped"]) == (100, 100, {})
    assert slow["planned_ms"]["p50"] == 50.0 and slow["planned_ms"]["p99"] == 50.0
    assert slow["measured_ms"]["p50"] == 50.5 and slow["measured_ms"]["max"] == 75.0
    free = k["free/z"]
    assert (free["delivered"], free["delayed"], free["groups"]) == (80, 0, [])
    ds = decisions_for(GROUPS, 3, keyexpr_matches, A_TO_B, "robot1/odom", [100] * 400)
    odom = k["robot1/odom"]
    assert odom["dropped"] == {"loss": sum(not d.delivered for d in ds)}
    assert odom["delivered"] == sum(d.delivered for d in ds) and odom["bytes"] == 40_000
    runs, cur = [], 0                       # runs of consecutive drops, from the rule
    for d in ds:
        if not d.delivered:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    runs += [cur] if cur else []
    assert odom["loss_bursts"]["count"] == len(runs) and odom["loss_bursts"]["max"] == max(runs)


def test_fidelity_counts_the_late_samples(bridge_rec):
    doc = _json("info", str(bridge_rec), "--json")
    fid = doc["fidelity"]
    delivered = sum(k["delivered"] for k in doc["keys"])
    assert fid["events"] == delivered and fid["late"] == 10     # slow/y 3, 13, ..., 93
    assert fid["tolerance_ms"] == LATE_MS and fid["flagged"]
    assert fid["max_lateness_ms"] == 25.0 and fid["lateness_ms"]["p50"] == 0.5
    assert _keys(doc)["slow/y"]["late"] == 10 and _keys(doc)["free/z"]["late"] == 0
    table = runner.invoke(app, ["info", str(bridge_rec)], env={"COLUMNS": "220"})
    assert table.exit_code == 0, table.output
    assert "timing NOT ok: 10 of" in table.stdout and "lost/x" in table.stdout
    assert "loss 60" in table.stdout


def test_lateness_meter_reads_a_lateness_as_it_reads_two_times():
    a, b = LatenessMeter(tolerance_ms=10.0), LatenessMeter(tolerance_ms=10.0)
    for due, now in ((1.0, 1.004), (2.0, 2.0125), (3.0, 3.011)):
        assert a.event(due, now) == b.late_by((now - due) * 1000.0)
    assert (a.events, a.late) == (b.events, b.late) == (3, 2)
    assert a.max_lateness_ms == pytest.approx(b.max_lateness_ms)


def test_inspect_filters_by_key_and_event(bridge_rec):
    res = runner.invoke(app, ["inspect", str(bridge_rec), "--key", "lost/**", "--format",
                              "ndjson"])
    assert res.exit_code == 0, res.output
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    assert len(rows) == 60 and {r["decision"] for r in rows} == {"loss"}
    assert [r["index"] for r in rows] == list(range(60))
    assert all("measured_ms" not in r for r in rows)
    late = [json.loads(x) for x in runner.invoke(app, [
        "inspect", str(bridge_rec), "--event", "late", "--format", "ndjson"]).stdout.splitlines()]
    assert [(r["key"], r["index"]) for r in late] == [("slow/y", i) for i in range(3, 100, 10)]
    delayed = runner.invoke(app, ["inspect", str(bridge_rec), "--event", "delayed",
                                  "--format", "ndjson"]).stdout.splitlines()
    k = _keys(_json("info", str(bridge_rec), "--json"))
    assert len(delayed) == k["slow/y"]["delayed"] + k["robot1/odom"]["delayed"] == 100
    table = runner.invoke(app, ["inspect", str(bridge_rec), "--limit", "5"],
                          env={"COLUMNS": "200"})
    assert table.exit_code == 0 and "raise --limit" in table.stderr


@pytest.mark.parametrize(("args", "words"), [
    (["inspect", "--episode", "1"], "--key"),
    (["inspect", "--key", "nothing/**"], "matches no recorded key"),
    (["inspect", "--key", "a//b"], "key expression"),
    (["inspect", "--event", "stale"], "choose from"),
    (["analyze", "--out", "x.mcap"], "no failure"),
    (["analyze", "--plot-episode", "1", "--plot"], "no episodes"),
])
def test_bad_flags_on_a_bridge_recording_exit_2(bridge_rec, args, words):
    res = runner.invoke(app, [args[0], str(bridge_rec), *args[1:]], env={"COLUMNS": "200"})
    assert res.exit_code == 2, res.output
    assert words in res.stderr and res.stderr.count("error:") == 1, res.stderr


def test_analyze_prints_per_key_results_and_plots_a_timeline(bridge_rec, tmp_path):
    doc = _json("analyze", str(bridge_rec), "--json", "--plot", "--plot-dir", str(tmp_path))
    assert doc["plots"] == [str(tmp_path / "timeline.png")]
    png = (tmp_path / "timeline.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "episodes" not in doc and "tags" not in doc            # no benchmark concepts
    assert _keys(doc)["lost/x"]["loss_bursts"]["max"] == 60
    table = runner.invoke(app, ["analyze", str(bridge_rec)], env={"COLUMNS": "220"})
    assert table.exit_code == 0, table.output
    assert "drop runs and forwarding lateness" in table.stdout
    assert "10 of 100" in table.stdout and "no failure-mode tags" in table.stderr


def test_every_channel_decodes_in_foxglove_and_payloads_are_exact(bridge_rec):
    counts = check_file(bridge_rec)
    assert counts == {TOPIC_SAMPLE: sum(STREAMS.values()), TOPIC_PAYLOAD: sum(STREAMS.values())}
    got = sorted((d["key"], int.from_bytes(b[:8], "little"), len(b)) for d, b in
                 payloads(bridge_rec))
    assert got == sorted((k, i, 100) for k, n in STREAMS.items() for i in range(n))
    # a dropped sample carries no measured delay at all (Foxglove has no null)
    assert all(("measured_ms" in s) == (s["decision"] == "delivered") for s in samples(bridge_rec))


def test_samples_due_after_a_stop_are_recorded_as_unsent(tmp_path):
    path = make(tmp_path / "u.mcap", [RuleGroup("slow/**", C(latency_ms=50.0))],
                {"slow/y": 20}, interval_ms=10.0, unsent_after_ms=100.0)
    k = _keys(_json("info", str(path), "--json"))["slow/y"]
    # due at 10 i + 50 ms: i <= 5 before the stop at 100 ms, the 14 others unsent
    assert (k["sent"], k["delivered"], k["unsent"], k["dropped"]) == (20, 6, 14, {})
    unsent = runner.invoke(app, ["inspect", str(path), "--event", "unsent", "--format",
                                 "ndjson"]).stdout.splitlines()
    assert [json.loads(x)["index"] for x in unsent] == list(range(6, 20))


def test_the_scheduler_hands_what_it_never_ran_to_abandon():
    from agentcomm.transport.link import _Scheduler
    sched = _Scheduler()
    ran, abandoned = [], []
    far = time.monotonic() + 3600.0
    for i in range(3):
        sched.at(far + i, lambda i=i: ran.append(i), lambda i=i: abandoned.append(i))
    sched.at(time.monotonic() - 1.0, lambda: ran.append("due"), lambda: abandoned.append("x"))
    sched.close(drain_s=0.0)
    # each exactly once: run or abandoned ("due" may run before the stop), in due order
    assert (ran, abandoned) in (([], ["x", 0, 1, 2]), (["due"], [0, 1, 2]))


def test_a_bridge_recording_without_samples_exits_2(tmp_path):
    from agentcomm.record.bridge import BridgeRecorder
    rec = BridgeRecorder(tmp_path / "e.mcap", {"seed": 0, "groups": []})
    rec.close({"forwarded": 0})
    for cmd in ("info", "inspect", "analyze"):
        res = runner.invoke(app, [cmd, str(tmp_path / "e.mcap")], env={"COLUMNS": "200"})
        assert res.exit_code == 2 and "holds no samples" in res.stderr, (cmd, res.output)
