"""Failure-mode tags from recordings (the tagging itself is agentcomm.failures)."""

from __future__ import annotations

import json

from mcap.reader import make_reader
from recordings import record
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.analyze import analyze, tags_path
from agentcomm.record.reader import Recording
from agentcomm.settings import ChannelSettings as C


def _tags(tmp_path, task, method, channel, episodes=3):
    rec = Recording.load(record(tmp_path / "a.mcap", task, method, channel, episodes=episodes))
    result = analyze(rec)
    assert not result.truth_mismatches and not result.skipped
    return result


def test_bandwidth_collapse_tags_waypoint_loss_for_every_agent(tmp_path):
    result = _tags(tmp_path, "nav", "full", C(bandwidth=1.0))
    lost = {(t.episode, t.agent) for t in result.tags if t.kind == "waypoint_loss"}
    assert lost == {(e, a) for e in range(3) for a in range(4)}
    assert {t.kind for t in result.tags} == {"waypoint_loss"}
    f = {x.kind: x for x in result.frequencies}
    assert f["waypoint_loss"].episodes_tagged == 3 and f["waypoint_loss"].fraction == 1.0


def test_clean_run_tags_nothing(tmp_path):
    assert _tags(tmp_path, "nav", "full", C()).tags == []
    assert _tags(tmp_path, "cp", "full", C()).tags == []


def test_cp_under_conflict_tags_detection_hallucination(tmp_path):
    result = _tags(tmp_path, "cp", "full", C(conflict=0.2))
    hall = [t for t in result.tags if t.kind == "detection_hallucination"]
    assert {t.episode for t in hall} == {0, 1, 2} and all(t.agent == -1 for t in hall)
    assert all(t.evidence["peak_cells"] >= 1 for t in hall)


def test_nav_under_stale_memory_tags_stale_chase(tmp_path):
    result = _tags(tmp_path, "nav", "full", C(stale_steps=10))
    chase = [t for t in result.tags if t.kind == "stale_chase"]
    assert chase and all(t.last_step - t.first_step + 1 >= 2 for t in chase)


def test_cli_analyze_writes_foxglove_events(tmp_path, nav_loss):
    out = tmp_path / "tags.mcap"
    res = CliRunner().invoke(app, ["analyze", str(nav_loss), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["tags"] and doc["tags_file"] == str(out)
    assert {f["kind"] for f in doc["frequencies"]} == {"waypoint_loss", "stale_chase",
                                                       "graceful_isolation"}
    with open(out, "rb") as f:
        r = make_reader(f)
        msgs = list(r.iter_messages(topics=["/agentcomm/tags"]))
        assert len(msgs) == len(doc["tags"])
        schema, channel, m = msgs[0]
        assert schema.name == "foxglove.Event" and channel.message_encoding == "json"
        ev = json.loads(m.data)
        meta = {kv["key"]: kv["value"] for kv in ev["metadata"]}
        t = doc["tags"][0]
        assert meta["kind"] == t["kind"] and int(meta["episode"]) == t["episode"]
        start = ev["timestamp"]["sec"] * 10**9 + ev["timestamp"]["nsec"]
        end = start + ev["duration"]["sec"] * 10**9 + ev["duration"]["nsec"]
        assert end >= start == m.log_time
    assert tags_path(nav_loss).name == "nav-loss.tags.mcap"


def test_cli_analyze_table(tmp_path, nav_loss):
    res = CliRunner().invoke(app, ["analyze", str(nav_loss), "--no-tags-file", "--list"])
    assert res.exit_code == 0, res.output
    assert "waypoint_loss" in res.stdout and "graceful_isolation" in res.stdout
    assert "no_directive_steps" in res.stdout  # --list shows the evidence
