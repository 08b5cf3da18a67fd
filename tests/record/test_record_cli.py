"""agentcomm info and inspect."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.reader import Recording

runner = CliRunner()


def test_info_json(nav_loss):
    res = runner.invoke(app, ["info", str(nav_loss), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    rec = Recording.load(nav_loss)
    assert doc["finished"] and doc["messages"] == rec.status.messages
    assert doc["duration_s"] > 0 and doc["start"] < doc["end"]
    assert doc["channels"]["/agentcomm/channel/tx"] == sum(len(e.tx) for e in rec.episodes.values())
    links = doc["links"]
    assert list(links) == [f"coordinator:agent{a}" for a in range(4)]
    for name, s in links.items():
        assert s["sent"] == 4 * 50
        assert s["sent"] == s["in_flight"] + s["dropped_loss"] + s["dropped_bandwidth"] \
            + s["dropped_budget"]
        assert 0.45 < s["drop_fraction"] < 0.75  # 60 % loss, 200 copies
        assert s["delay_steps"]["p50"] == s["delay_steps"]["max"] == 2  # 80 ms = 2 steps
        assert s["delivered"] == sum(1 for e in rec.episodes.values() for x in e.rx
                                     if x["link"] == name and x["event"] == "delivered")
    assert doc["conditions"] == [{"task": "nav", "method": "full",
                                  "condition": "latency_ms=80.0,loss=0.6", "episodes": 4}]
    eps = doc["episodes"]
    assert [e["seed"] for e in eps] == [42, 43, 44, 45] and all(e["finished"] for e in eps)
    assert all(e["steps"] == 50 and "performance" in e["scores"] for e in eps)
    assert doc["run"]["mode"] == "in-process"


def test_info_table(nav_loss):
    res = runner.invoke(app, ["info", str(nav_loss)])
    assert res.exit_code == 0, res.output
    for word in ("finished (indexed;", "chunk CRCs verified", "/agentcomm/channel/tx",
                 "coordinator:agent2", "delay p50", "performance", "latency_ms=80.0,loss=0.6"):
        assert word in res.stdout, word


def test_inspect_filters(nav_loss):
    res = runner.invoke(app, ["inspect", str(nav_loss), "--episode", "3", "--link",
                              "coordinator:agent2", "--event", "dropped", "--format", "ndjson"])
    assert res.exit_code == 0, res.output
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    want = [x for x in Recording.load(nav_loss).episodes[3].tx
            if x["link"] == "coordinator:agent2" and x["event"] == "dropped"]
    assert rows and len(rows) == len(want)
    assert all(r["episode"] == 3 and r["link"] == "coordinator:agent2" and r["reason"] == "loss"
               and r["topic"] == "/agentcomm/channel/tx" for r in rows)
    res = runner.invoke(app, ["inspect", str(nav_loss), "--episode", "1", "--link",
                              "coordinator:2", "--start", "10", "--end", "12", "--format",
                              "ndjson"])
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    assert rows and {r["step"] for r in rows} <= {10, 11, 12}
    assert {r["topic"] for r in rows} <= {"/agentcomm/channel/tx", "/agentcomm/channel/rx"}
    res = runner.invoke(app, ["inspect", str(nav_loss), "--event", "end", "--event", "start",
                              "--format", "ndjson"])
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    assert len(rows) == 8
    res = runner.invoke(app, ["inspect", str(nav_loss), "--event", "delayed", "--limit", "5"])
    assert res.exit_code == 0 and "5 events" in res.stdout and "delayed" in res.stdout


def test_inspect_and_info_errors(tmp_path, nav_loss):
    res = runner.invoke(app, ["inspect", str(nav_loss), "--link", "coordinator-agent2"])
    assert res.exit_code == 2 and "SENDER:RECEIVER" in res.output
    res = runner.invoke(app, ["inspect", str(nav_loss), "--event", "lost"])
    assert res.exit_code == 2 and "unknown --event lost" in " ".join(res.output.split())
    res = runner.invoke(app, ["inspect", str(nav_loss), "--format", "csv"])
    assert res.exit_code == 2 and "table or ndjson" in res.output
    res = runner.invoke(app, ["inspect", str(nav_loss), "--start", "5", "--end", "2"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["info", str(tmp_path)])
    assert res.exit_code == 2 and "directory" in res.output
    res = runner.invoke(app, ["inspect", str(nav_loss), "--link", "agent0:agent1",
                              "--format", "ndjson"])
    assert res.exit_code == 0 and "no link agent0:agent1" in " ".join(res.output.split())
