"""The channel-model flags of ``bench`` (and ``up``): parsing, files, one-line errors, help."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.settings import ChannelSettings

SMALL = ["bench", "--task", "nav", "--method", "full", "--episodes", "2", "--json"]


def invoke(args):
    return CliRunner().invoke(app, args)


def flat(text: str) -> str:
    return " ".join(text.split())


def channel_of(result) -> ChannelSettings:
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout.strip().splitlines()[-1])
    return ChannelSettings.from_dict(doc["settings"]["channel"])


def test_netem_flags_reach_the_settings(tmp_path):
    up = tmp_path / "cell.up"
    up.write_text("\n".join(str(ms) for ms in range(1, 101)) + "\n")
    sched = tmp_path / "outage.toml"
    sched.write_text("[[change]]\nfrom = 10\nto = 14\nloss = 1.0\n")
    ch = channel_of(invoke([*SMALL, "--gemodel", "0.05,0.3", "--jitter-ms", "40",
                            "--jitter-dist", "pareto", "--latency-ms", "80", "--reorder", "0.1",
                            "--duplicate", "0.05", "--ber", "1e-5", "--rate-bps", "2e6",
                            "--queue-bytes", "20000", "--trace-up", str(up),
                            "--schedule", str(sched), "--conflict", "0.1",
                            "--conflict-mode", "message"]))
    assert ch.gemodel == (0.05, 0.3, 1.0, 0.0)
    assert (ch.jitter_ms, ch.jitter_dist, ch.reorder, ch.duplicate) == (40, "pareto", 0.1, 0.05)
    assert (ch.ber, ch.rate_bps, ch.queue_bytes) == (1e-5, 2e6, 20000)
    assert ch.trace_up == tuple(range(1, 101)) and ch.trace_down is None
    assert ch.schedule[0].start == 10 and ch.conflict_mode == "message"
    ch = channel_of(invoke([*SMALL, "--loss", "0.4", "--burst", "0.9", "--burst-reading",
                            "persistence"]))
    assert ch.burst_reading == "persistence"
    ch = channel_of(invoke([*SMALL, "--loss-state", "0.1,0.5,0.2,0.6,0.01"]))
    assert ch.loss_state == (0.1, 0.5, 0.2, 0.6, 0.01)


@pytest.mark.parametrize("args,msg", [
    (["--gemodel", "0.1,x"], "--gemodel takes comma-separated fractions"),
    (["--gemodel", "0.1", "--loss", "0.2"], "--gemodel defines the loss itself"),
    (["--loss", "0.8", "--burst", "0", "--burst-reading", "persistence"], "--burst >= 0.808"),
    (["--trace-up", "/nonexistent/cell.up"], "--trace-up /nonexistent/cell.up: cannot read"),
    (["--jitter-dist", "gamma", "--jitter-ms", "5"], "--jitter-dist 'gamma' is unknown"),
    (["--queue-bytes", "100"], "needs --rate-bps or --trace-up/--trace-down"),
])
def test_bad_values_are_one_line_errors_with_exit_2(args, msg):
    r = invoke([*SMALL, *args])
    assert r.exit_code == 2, r.output
    assert msg in flat(r.output)
    assert "Traceback" not in r.output


def test_bad_trace_and_schedule_files(tmp_path):
    bad = tmp_path / "bad.up"
    bad.write_text("10\n5\n")
    r = invoke([*SMALL, "--trace-up", str(bad)])
    assert r.exit_code == 2 and "line 2: timestamp 5 comes after 10" in flat(r.output)
    sched = tmp_path / "s.toml"
    sched.write_text("[[change]]\nfrom = 3\nlosss = 1\n")
    r = invoke([*SMALL, "--schedule", str(sched)])
    assert r.exit_code == 2 and "cannot set 'losss'" in flat(r.output)


def test_help_groups_the_flags_by_model():
    for cmd in ("bench", "up"):
        r = CliRunner().invoke(app, [cmd, "--help"], env={"COLUMNS": "200"})
        assert r.exit_code == 0
        text = r.output
        panels = ["AgentComm-Bench dimensions", "Loss models (netem", "Delay models (netem",
                  "The wire", "Link rate, traces and schedules"]
        pos = [text.index(p) for p in panels]
        assert pos == sorted(pos)
        # each flag sits in its model's panel
        assert pos[1] < text.index("--gemodel") < pos[2]
        assert pos[2] < text.index("--jitter-ms") < pos[3]
        assert pos[4] < text.index("--trace-up")




def test_a_trace_no_link_uses_is_warned_about(tmp_path):
    up = tmp_path / "cell.up"
    up.write_text("5\n10\n")
    r = invoke([*SMALL, "--trace-up", str(up)])
    assert r.exit_code == 0
    assert "warning: --trace-up limits the links agents send on, and nav has none" in flat(
        r.stderr)
    r = invoke([*SMALL[:2], "cp", *SMALL[3:], "--trace-up", str(up)])
    assert r.exit_code == 0 and "warning" not in r.stderr
