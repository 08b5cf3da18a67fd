"""Recording and replay under the channel models of docs/channel-models.md: the models whose
decisions the log holds (loss and delay) replay exactly; the others are skipped, saying why."""

from __future__ import annotations

import pytest
from recordings import record

from agentcomm.record.reader import Recording
from agentcomm.record.replay import replay
from agentcomm.settings import ChannelSettings as C


@pytest.mark.parametrize(("task", "method", "channel"), [
    ("nav", "resilient", C(gemodel=(0.1, 0.3, 0.9, 0.02), latency_ms=80.0, jitter_ms=60.0,
                           jitter_dist="pareto", reorder=0.1)),
    ("cp", "full", C(loss_state=(0.1, 0.4, 0.2, 0.5, 0.02), conflict=0.2,
                     conflict_mode="message")),
    ("search", "full", C(loss=0.4, burst=0.9, burst_reading="persistence")),
])
def test_replay_reproduces_recordings_of_loss_and_delay_models(tmp_path, task, method,
                                                                channel):
    rec = Recording.load(record(tmp_path / "r.mcap", task, method, channel, episodes=2))
    result = replay(rec)
    assert [o.match for o in result.outcomes] == [True] * 2


@pytest.mark.parametrize("channel,flag", [(C(duplicate=0.3), "--duplicate"),
                                          (C(ber=1e-4), "--ber"),
                                          (C(rate_bps=2e5), "--rate-bps")])
def test_models_the_log_cannot_replay_are_skipped_with_the_reason(tmp_path, channel, flag):
    rec = Recording.load(record(tmp_path / "r.mcap", "nav", "full", channel, episodes=2))
    result = replay(rec)
    assert not result.outcomes
    assert all(f"replaying a run with {flag} is not supported yet" in why
               for why in result.skipped.values()) and len(result.skipped) == 2


def test_info_counts_queue_and_bit_error_drops(tmp_path):
    import json

    from typer.testing import CliRunner

    from agentcomm.cli import app
    path = record(tmp_path / "r.mcap", "nav", "full",
                  C(rate_bps=2e5, queue_bytes=4000, ber=2e-5), episodes=2)
    res = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert res.exit_code == 0, res.output
    links = json.loads(res.stdout)["links"]
    assert sum(s["dropped_queue"] for s in links.values()) > 0
    assert sum(s["dropped_corrupt"] for s in links.values()) > 0
    for s in links.values():
        assert s["sent"] == s["in_flight"] + sum(s[f"dropped_{r}"] for r in (
            "loss", "bandwidth", "budget", "queue", "corrupt"))
    res = CliRunner().invoke(app, ["info", str(path)])
    assert res.exit_code == 0 and "queue" in res.output and "bit" in res.output
