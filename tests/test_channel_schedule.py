"""Schedules (channel/schedule.py): channel parameters over step ranges."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.channel import Channel, rules
from agentcomm.channel.schedule import ScheduledChannel, ScheduleError, parse_schedule
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, ScheduleChange, SettingsError

COORD = Topology.coordinator_to_agents(4)
A2A = Topology.all_to_all(3)

OUTAGE = """
# loss 0 -> 1.0 from 0.4 s to 0.56 s (steps 10..13 at 40 ms)
[[change]]
from_s = 0.4
to_s = 0.56
loss = 1.0

[[change]]
from = 20
to = 30
latency_ms = [0, 360]
"""


def run(settings, topo=COORD, e=4, steps=40, copies=1):
    ch = Channel([settings] * e if not isinstance(settings, list) else settings,
                 42 + np.arange(e), topo, steps, copies, 16)
    m = topo.n_messages
    txs, dls = [], []
    for t in range(steps):
        out = Outgoing(np.full((e, m, 16), (t + 1) / 64, np.float32), np.ones((e, m, copies), bool),
                       np.full((e, m, copies), 16, np.int64), np.full((e, m, copies), 32, np.int64))
        txs.append(ch.transmit(t, out))
        dls.append(ch.deliver(t))
    return ch, txs, dls


def test_parse_toml_and_yaml_alike():
    a = parse_schedule(OUTAGE, 40.0)
    assert a == (ScheduleChange(10, 14, (("loss", 1.0),)),
                 ScheduleChange(20, 30, (("latency_ms", (0, 360)),)))
    yaml_text = """
change:
  - {from_s: 0.4, to_s: 0.56, loss: 1.0}
  - {from: 20, to: 30, latency_ms: [0, 360]}
"""
    pytest.importorskip("yaml", reason="YAML schedules need PyYAML")
    assert parse_schedule(yaml_text, 40.0, "yaml") == a


@pytest.mark.parametrize("text,msg", [
    ("[[change]]\nfrom = 3\nto = 2\nloss = 0.1\n", "schedule 'to'"),
    ("[[change]]\nfrom = 3\nlosss = 0.1\n", "cannot set 'losss'"),
    ("[[change]]\nfrom = 3\nstep_ms = 10\n", "cannot set 'step_ms'"),
    ("[[change]]\nfrom = 3\nlatency_ms = [0, 100]\n", "ramp of latency_ms needs a 'to'"),
    ("[[change]]\nfrom = 1\nfrom_s = 1.0\nloss = 0.1\n", "not both"),
    ("x = 1\n", "a schedule is a list of changes"),
    ("[[change\n", "not valid TOML"),
])
def test_parse_errors_name_the_fix(text, msg):
    with pytest.raises(ScheduleError, match=msg):
        parse_schedule(text, 40.0)


def test_every_step_must_be_valid_settings():
    with pytest.raises(SettingsError, match=r"schedule change 1 \(steps 0-5\) at step 4: --loss"):
        ChannelSettings(schedule=(ScheduleChange(0, 5, (("loss", (0.0, 2.0)),)),))
    with pytest.raises(SettingsError, match="--reorder .* needs --latency-ms"):
        ChannelSettings(schedule=(ScheduleChange(0, 5, (("reorder", 0.2),)),))


def test_outage_and_ramp_through_the_channel():
    s = ChannelSettings(schedule=parse_schedule(OUTAGE, 40.0))
    ch, txs, dls = run(s)
    assert isinstance(ch, ScheduledChannel)
    for t, tx in enumerate(txs):
        lost = (tx.reason == rules.DROP_LOSS).all()
        assert lost == (10 <= t < 14), t
        want = s.at_step(t).latency_steps
        fly = tx.reason == rules.IN_FLIGHT
        assert (tx.arrival[fly] == t + want).all()
    # the ramp: 0 ms at step 20 .. 360 ms at step 29, in 40 ms steps
    assert [s.at_step(t).latency_steps for t in (19, 20, 24, 29, 30)] == [0, 0, 4, 9, 0]
    # copies sent during the ramp arrive later than copies sent after it: some overtaking
    arrivals = [(t, int(tx.arrival[0, 0, 0])) for t, tx in enumerate(txs)]
    assert any(a1 > a2 for (t1, a1), (t2, a2) in zip(arrivals, arrivals[1:], strict=False))
    # every delivered copy is handed exactly at its arrival step
    for t, dl in enumerate(dls):
        for e_, li in zip(*np.nonzero(dl.present), strict=True):
            sent = int(dl.send_step[e_, li])
            assert txs[sent].arrival[e_, li, dl.copy[e_, li]] == t


def test_each_step_decides_as_a_plain_channel_with_that_steps_settings():
    """Without state crossing a change (loss, conflict), step t's decisions are those of a
    plain channel under at_step(t): the same draws, only the parameters moved."""
    sched = (ScheduleChange(5, 15, (("loss", 0.6), ("conflict", 0.2))),
             ScheduleChange(10, 25, (("gemodel", (0.1, 0.3, 1.0, 0.0)), ("loss", 0.0))))
    s = ChannelSettings(loss=0.2, schedule=sched)
    _, txs, dls = run(s, e=6, steps=30)
    plain = {}
    for t in range(30):
        st = s.at_step(t)
        if st not in plain:
            plain[st] = run(st, e=6, steps=30)
        _, ptx, pdl = plain[st]
        np.testing.assert_array_equal(txs[t].reason, ptx[t].reason)
        np.testing.assert_array_equal(dls[t].content, pdl[t].content)


def test_state_crosses_changes_in_flight_queues_and_memory():
    sched = (ScheduleChange(10, 20, (("rate_bps", 2_000.0),)),
             ScheduleChange(15, 30, (("stale_steps", 3), ("ber", 1e-3), ("duplicate", 0.5))))
    s = ChannelSettings(latency_ms=80, schedule=sched)
    ch, txs, dls = run(s, topo=A2A, e=3, steps=40)
    # in the rate-limited range copies queue up; after it the backlog leaves at once
    waits = [int((tx.arrival[tx.reason == rules.IN_FLIGHT] - t).max(initial=0))
             for t, tx in enumerate(txs)]
    assert max(waits[:10]) == 2 and max(waits[10:20]) > 2
    # copies queued before step 20 still arrive (after it), none is lost to the change
    arrived_late = sum(int(dl.present.sum()) for dl in dls[20:25])
    assert arrived_late > 0
    # stale repeats only while the schedule asks for them
    assert not any(dl.stale.any() for dl in dls[:15])
    assert any(dl.stale.any() for dl in dls[15:30])
    a = run(s, topo=A2A, e=3, steps=40)
    for d1, d2 in zip(dls, a[2], strict=True):
        np.testing.assert_array_equal(d1.content.view(np.uint32), d2.content.view(np.uint32))


def test_bench_runs_a_schedule_and_records_it(tmp_path):
    ch = ChannelSettings(schedule=parse_schedule(OUTAGE, 40.0))
    s = BenchSettings(tasks=("nav",), methods=("full", "resilient"), channel=ch, episodes=4)
    res = run_bench(s)
    assert BenchSettings.from_dict(s.to_dict()) == s
    sched = [r for r in res.episodes if r.condition != "clean"]
    assert len(sched) == 8 and "schedule=10-14:loss=1.0" in sched[0].condition
    again = run_bench(s)
    assert [r.performance for r in res.episodes] == [r.performance for r in again.episodes]


def test_loss_models_replace_each_other_in_a_change():
    base = ChannelSettings(gemodel=(0.05, 0.3, 1.0, 0.0),
                           schedule=(ScheduleChange(10, 14, (("loss", 1.0),)),
                                     ScheduleChange(20, 25, (("loss_state", (0.1,)),))))
    assert base.at_step(12).loss_model == "bernoulli" and base.at_step(12).loss == 1.0
    assert base.at_step(5).loss_model == "gemodel"
    assert base.at_step(22).loss_model == "4-state" and base.at_step(22).gemodel is None
    _, txs, _ = run(base, steps=30)
    assert all((txs[t].reason == rules.DROP_LOSS).all() for t in range(10, 14))
