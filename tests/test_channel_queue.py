"""A rate-limited link with a queue (channel/queue.py) and Mahimahi traces (channel/trace.py).
Nothing here is random: the expected delays are computed by hand from the capacities."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.channel import Channel, queue, rules, trace
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.wire import Encoding, wire_size

COORD = Topology.coordinator_to_agents(4)
A2A = Topology.all_to_all(3)
FULL = wire_size(400, Encoding.F32) * 8          # bits of one full-precision copy on the wire


def run(settings, topo=COORD, e=3, steps=30, copies=1, n=400, sent_fn=None):
    ch = Channel([settings] * e, 42 + np.arange(e), topo, steps, copies, 400)
    m = topo.n_messages
    txs, dls = [], []
    for t in range(steps):
        sent = np.ones((e, m, copies), bool) if sent_fn is None else sent_fn(e, m, copies, t)
        out = Outgoing(np.full((e, m, 400), (t + 1) / 64, np.float32), sent,
                       np.full((e, m, copies), n, np.int64), np.full((e, m, copies), 32, np.int64))
        txs.append(ch.transmit(t, out))
        dls.append(ch.deliver(t))
    return ch, txs, dls


def test_enqueue_by_hand():
    backlog = np.array([[500.0]])
    cap = np.array([[[1000.0, 1000.0, 0.0, 1000.0, 1000.0]]])
    sizes = np.array([[[400, 700, 900]]])
    acc, extra, left = queue.enqueue(backlog, cap, sizes, np.ones((1, 1, 3), bool),
                                     np.array([np.inf]))
    # ahead of each copy: 900, 1600, 2500 bits; served 1000, 2000, 2000, 3000
    assert acc.all() and extra.tolist() == [[[0, 1, 3]]]
    assert left.tolist() == [[1500.0]]
    acc, extra, left = queue.enqueue(backlog, cap, sizes, np.ones((1, 1, 3), bool),
                                     np.array([1700.0]))
    # drop-tail: 500 + 400 fits, + 700 = 1600 fits, + 900 = 2500 > 1700 is dropped
    assert acc.tolist() == [[[True, True, False]]] and left.tolist() == [[600.0]]


def test_half_rate_link_delays_grow_one_step_per_step():
    rate = FULL / 2 / 0.040                          # half a copy per 40 ms step
    ch, txs, dls = run(ChannelSettings(rate_bps=rate))
    for t, tx in enumerate(txs):
        # copy t leaves when (t + 1) copies of bits are served: after 2 (t + 1) steps
        want = t + (t + 1) if 2 * (t + 1) <= 30 else None
        got = tx.arrival[0, 0, 0]
        if want is not None:
            assert got == want, (t, got)
        assert (tx.reason == rules.IN_FLIGHT).all()
    # a delivery every other step, the copies in order
    handed = [int(dl.send_step[0, 0]) for dl in dls if dl.present[0, 0]]
    assert handed == sorted(handed) and len(handed) == 15


def test_queue_limit_drops_when_full_and_the_rest_wait():
    rate = FULL / 2 / 0.040
    limit = int(2.5 * FULL / 8)                     # room for two copies, not three
    _, txs, _ = run(ChannelSettings(rate_bps=rate, queue_bytes=limit), steps=40)
    reasons = np.array([tx.reason[0, 0, 0] for tx in txs])
    dropped = reasons == rules.DROP_QUEUE
    assert dropped.any() and not dropped[:3].any()
    # in steady state the link carries half a copy per step: every other copy is dropped
    assert abs(dropped[10:].mean() - 0.5) < 0.1
    delays = np.array([tx.arrival[0, 0, 0] - t for t, tx in enumerate(txs)])[~dropped]
    assert delays.max() <= 3                           # bounded by the queue, not growing


def test_fast_link_changes_nothing():
    base = ChannelSettings(latency_ms=80, loss=0.3)
    fast = ChannelSettings(latency_ms=80, loss=0.3, rate_bps=1e9)
    _, a, da = run(base, e=10)
    _, b, db = run(fast, e=10)
    for x, y, u, v in zip(a, b, da, db, strict=True):
        np.testing.assert_array_equal(x.reason, y.reason)
        np.testing.assert_array_equal(x.arrival, y.arrival)
        np.testing.assert_array_equal(u.content, v.content)


def test_lost_copies_use_capacity():
    rate = FULL / 0.040                                # exactly one copy per step
    _, txs, _ = run(ChannelSettings(rate_bps=rate, loss=0.5), e=20, copies=2, steps=20)
    # two copies a step on a one-copy link: copy 1 waits one step more each step, lost or not
    for t, tx in enumerate(txs[:10]):
        fly = tx.reason[..., 1] == rules.IN_FLIGHT
        assert (tx.arrival[..., 1][fly] == t + t + 1).all()


# ---------------------------------------------------------------------------------- traces

def write_trace(path, stamps) -> str:
    path.write_text("\n".join(str(s) for s in stamps) + "\n")
    return path.read_text()


def test_trace_parsing_and_repetition(tmp_path):
    text = write_trace(tmp_path / "t.up", [0, 10, 10, 25, 40])
    ts = trace.parse_trace(text)
    assert ts == (0, 10, 10, 25, 40)
    # period 40: opportunities at 0,10,10,25,40 | 40,50,50,65,80 | 80,...
    per = trace.opportunities_per_step(ts, 4, 20.0)
    #  [0,20): 0,10,10 -> 3; [20,40): 25 -> 1; [40,60): 40,40,50,50 -> 4; [60,80): 65 -> 1
    assert per.tolist() == [3, 1, 4, 1]
    assert trace.mean_rate_bps(ts) == pytest.approx(5 * 1500 * 8 / 0.040)
    for bad, msg in (("5\n3\n", "must not decrease"), ("0\n", "period"), ("", "no timestamps"),
                     ("1\nx\n", "line 2")):
        with pytest.raises(trace.TraceError, match=msg):
            trace.parse_trace(bad)


def test_trace_outage_holds_copies_until_capacity_returns(tmp_path):
    # one opportunity per ms (12 Mbit/s) except an outage from 200 to 600 ms; period 1000 ms
    stamps = [ms for ms in range(1, 1001) if not 200 <= ms < 600]
    ts = trace.parse_trace(write_trace(tmp_path / "outage.down", stamps))
    s = ChannelSettings(trace_down=ts)
    ch, txs, dls = run(s, steps=25)
    arrivals = np.array([tx.arrival[0, 0, 0] for tx in txs])
    sent = np.arange(25)
    # before the outage copies pass at once; during it they wait until step 15 (600 ms)
    assert (arrivals[:4] == sent[:4]).all()
    assert (arrivals[5:15] >= 15).all()
    assert arrivals[5] == 15                         # the first waiting copy leaves first
    assert (np.diff(arrivals) >= 0).all()            # FIFO: never reordered
    cap = queue.link_capacity(s, COORD, 25)
    assert (cap[:, 5:15] == 0).all() and (cap[:, 0] > 0).all()


def test_up_and_down_traces_pick_links_by_direction(tmp_path):
    up = trace.parse_trace(write_trace(tmp_path / "u", [5, 10]))
    down = trace.parse_trace(write_trace(tmp_path / "d", [1, 2, 3, 10]))
    s = ChannelSettings(trace_up=up, trace_down=down, step_ms=10)
    # [0,10): 1,2,3 -> 3 down; then 10,11,12,13 -> 4 each step.  Up: 5 | 10,15 | 20,25 ...
    assert (queue.link_capacity(s, COORD, 5) == np.array([3, 4, 4, 4, 4]) * 12000).all()
    assert (queue.link_capacity(s, A2A, 5) == np.array([1, 2, 2, 2, 2]) * 12000).all()
    only_up = queue.link_capacity(ChannelSettings(trace_up=up), COORD, 5)
    assert np.isinf(only_up).all()


def test_queue_and_trace_settings():
    with pytest.raises(SettingsError, match="--queue-bytes .* needs --rate-bps or --trace"):
        ChannelSettings(queue_bytes=1000)
    with pytest.raises(SettingsError, match="--trace-up: a trace is non-decreasing"):
        ChannelSettings(trace_up=(5, 3))
    s = ChannelSettings(trace_up=tuple(range(1, 101)), rate_bps=1e6)
    assert ChannelSettings.from_dict(s.to_dict()) == s
    assert "trace_up=100op/100ms" in s.label()
    assert np.isinf(queue.capacities([ChannelSettings()], COORD, 3, [42])).all()


def test_random_trace_start_offsets_each_link_and_episode(tmp_path):
    stamps = [*range(1, 1000, 7), 1000]         # 1000 ms period (the last stamp)
    ts = trace.parse_trace(write_trace(tmp_path / "t", stamps))
    # an offset o means the episode starts o ms into the repeating trace
    full = trace.opportunities_per_step(ts, 75, 40.0)              # 3 s: three periods
    for o in (0, 120, 999):
        shifted = trace.opportunities_per_step(ts, 25, 40.0, o)
        when = np.array([s + p for p in (0, 1000, 2000) for s in stamps])
        want = np.bincount(((when[when >= o] - o) // 40)[(when[when >= o] - o) < 1000],
                           minlength=25)
        assert shifted.tolist() == want.tolist()
    assert full.sum() == 3 * len(stamps) - 1     # the third period's last one is at 3000 ms
    s = ChannelSettings(trace_down=ts, trace_start="random")
    caps = queue.capacities([s] * 3, COORD, 25, [42, 43, 42])
    assert not np.array_equal(caps[0, 0], caps[0, 1])               # links differ
    assert not np.array_equal(caps[0], caps[1])                      # episodes differ
    np.testing.assert_array_equal(caps[0], caps[2])                  # same seed, same start
    with pytest.raises(SettingsError, match="--trace-start needs --trace-up or --trace-down"):
        ChannelSettings(trace_start="random")


def test_links_of_a_sender_share_one_queue_and_capacity():
    rate = FULL / 0.040                                # one copy per step
    _, own, _ = run(ChannelSettings(rate_bps=rate), steps=6)
    assert all((tx.arrival[0, :, 0] == t).all() for t, tx in enumerate(own))
    _, shared, _ = run(ChannelSettings(rate_bps=rate, link_share="sender"), steps=6)
    for t, tx in enumerate(shared):
        # the coordinator's 4 links share it: the copy for link l of step t is the
        # (4t + l + 1)-th, served at the end of step 4t + l, i.e. 3t + l steps late (the
        # episode's end, 6, means never)
        assert tx.arrival[0, :, 0].tolist() == [min(4 * t + li, 6) for li in range(4)], t
    # all-to-all with 3 agents: each sender's 2 links share its queue, senders do not
    _, a2a, _ = run(ChannelSettings(rate_bps=rate, link_share="sender"), topo=A2A, steps=3)
    senders = np.asarray(A2A.link_sender)
    for t, tx in enumerate(a2a):
        for s in np.unique(senders):
            mine = np.flatnonzero(senders == s)
            assert tx.arrival[0, mine, 0].tolist() == [min(2 * t + k, 3) for k in range(len(mine))]
    with pytest.raises(SettingsError, match="--link-share .* needs --rate-bps"):
        ChannelSettings(link_share="sender")
