"""Live control (``agentcomm ctl set``), the pure part: a change taken at a step is a schedule
change from that step on, and a channel swapped for it at that step decides exactly as one
that had the change from the start (what ``replay`` runs)."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.channel import Channel
from agentcomm.channel.schedule import live_settings, rescheduled, with_live_changes
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, ScheduleChange, SettingsError

COORD = Topology.coordinator_to_agents(3)
A2A = Topology.all_to_all(3)
STEPS, DIM = 30, 16


def _out(t: int, e: int, topo: Topology, copies: int) -> Outgoing:
    rng = np.random.default_rng(t)  # inputs only; the channel's draws come from the seeds
    m = topo.n_messages
    return Outgoing(rng.random((e, m, DIM), dtype=np.float32),
                    rng.random((e, m, copies)) < 0.9,
                    rng.integers(1, DIM + 1, (e, m, copies)),
                    np.full((e, m, copies), 32, np.int64))


def _steps(ch: Channel, lo: int, hi: int, topo: Topology, copies: int) -> list:
    out = []
    for t in range(lo, hi):
        tx = ch.transmit(t, _out(t, len(ch.seeds), topo, copies))
        out.append((tx, ch.deliver(t)))
    return out


def _same(a: list, b: list) -> None:
    for (ta, da), (tb, db) in zip(a, b, strict=True):
        for f in ("reason", "kept", "arrival"):
            np.testing.assert_array_equal(getattr(ta, f), getattr(tb, f))
        for f in da.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(da, f), getattr(db, f))


@pytest.mark.parametrize("topo", [COORD, A2A], ids=["coord", "a2a"])
@pytest.mark.parametrize("base,values", [
    (ChannelSettings(), {"loss": 1.0}),
    (ChannelSettings(latency_ms=80, async_steps=2, loss=0.2), {"loss": 0.7, "latency_ms": 200}),
    (ChannelSettings(stale_steps=2, conflict=0.05), {"bandwidth": 0.5, "stale_steps": 0}),
    (ChannelSettings(loss=0.3, burst=0.6), {"latency_ms": 120, "jitter_ms": 40}),
    (ChannelSettings(schedule=(ScheduleChange(4, 9, (("loss", 1.0),)),)), {"async_steps": 3}),
], ids=["outage", "delays", "stale", "burst-jitter", "on-a-schedule"])
@pytest.mark.parametrize("at", [0, 7, 29])
def test_a_swap_at_a_step_decides_as_the_change_from_the_start(topo, base, values, at):
    e, copies = 3, 2
    changed = with_live_changes(base, [(at, values)])
    whole = Channel([changed] * e, 42 + np.arange(e), topo, STEPS, copies, DIM)
    want = _steps(whole, 0, STEPS, topo, copies)
    live = Channel([base] * e, 42 + np.arange(e), topo, STEPS, copies, DIM)
    got = _steps(live, 0, at, topo, copies)
    live = rescheduled(live, [changed] * e, at)
    got += _steps(live, at, STEPS, topo, copies)
    _same(got, want)
    np.testing.assert_array_equal(live.load.messages, whole.load.messages)


def test_two_changes_the_later_wins_from_its_step():
    s = with_live_changes(ChannelSettings(), [(3, {"loss": 0.5}), (6, {"loss": 1.0})])
    assert [s.at_step(t).loss for t in (0, 3, 5, 6, 29)] == [0.0, 0.5, 0.5, 1.0, 1.0]


def test_a_per_copy_release_carries_over_too():
    # The realtime proxy hands copies one by one (Channel.release): its state moves as well.
    base, values = ChannelSettings(latency_ms=40), {"loss": 1.0}
    ch = Channel([base], np.array([7]), COORD, STEPS, 1, DIM)
    for t in range(5):
        ch.transmit(t, _out(t, 1, COORD, 1))
    new = rescheduled(ch, [with_live_changes(base, [(5, values)])], 5)
    h = new.release(0, 0, 5, 4, 0, np.ones(DIM, np.float32))
    assert h is not None and h.send_step == 4  # sent before the change: still delivered
    tx = new.transmit(5, _out(5, 1, COORD, 1))
    assert (tx.arrival < 0).all()  # from the change on: an outage


@pytest.mark.parametrize("values,msg", [
    ({"loss": 1.5}, "--loss"),
    ({"latency_ms": -1}, "--latency-ms"),
    ({"step_ms": 20}, "cannot set 'step_ms'"),
    ({"budget": 1.0}, "cannot set 'budget'"),
    ({"burst_reading": "persistence"}, "--burst-reading needs --burst"),
])
def test_bad_live_values_are_refused_naming_the_flag(values, msg):
    with pytest.raises(SettingsError, match=msg):
        live_settings(ChannelSettings(), values)


def test_live_settings_is_the_flat_view_and_keeps_the_runs_schedule():
    sched = (ScheduleChange(4, 9, (("loss", 1.0),)),)
    s = live_settings(ChannelSettings(latency_ms=40, schedule=sched), {"loss": 0.5})
    assert (s.loss, s.latency_ms, s.schedule) == (0.5, 40, sched)
    # a loss change drops a gemodel, as a schedule change does
    g = live_settings(ChannelSettings(gemodel=(0.1, 0.5, 1.0, 0.0)), {"loss": 0.2})
    assert g.gemodel is None and g.loss == 0.2


# -- authorisation and the ledger (agentcomm.protocol.auth, agentcomm.protocol.live) ----------

def _keys(label: str, master: bytes):
    from agentcomm.protocol.auth import derive_role_keys, roster
    return derive_role_keys(master, label, roster(4))


def _query(values=None):
    from agentcomm.protocol.auth import OPERATOR_NODE
    from agentcomm.protocol.live import request
    from agentcomm.protocol.lockstep import PROXY
    from agentcomm.wire import Kind, encode_control
    return encode_control(Kind.CONTROL, sender=OPERATOR_NODE, receiver=PROXY, stamp=0,
                          episode=0, body=request("set", "n" * 16, values or {"loss": 1.0}))


KEY = "agentcomm/r1/ctl/channel"


def test_the_operator_shares_a_key_with_the_proxy_alone():
    from agentcomm.protocol.auth import OPERATOR, new_master
    m = new_master()
    assert _keys(OPERATOR, m).peers() == ["proxy"]
    assert OPERATOR in _keys("proxy", m).peers()
    for label in ("env", "coordinator", "up", "agent-0"):
        assert OPERATOR not in _keys(label, m).peers()  # no tag for it on any broadcast
    # the operator's key file derived from the master key file (a LAN's --run-key)
    import json

    from agentcomm.protocol.auth import FILE_FORMAT, RoleKeys
    doc = json.dumps({"format": FILE_FORMAT, "master": m.hex(), "agents": 4})
    assert RoleKeys.from_json(doc, want=OPERATOR).pairs == _keys(OPERATOR, m).pairs


def test_a_set_checks_out_only_signed_by_the_runs_operator():
    from agentcomm.protocol.auth import OPERATOR, AuthError, new_master
    m = new_master()
    proxy = _keys("proxy", m)
    msg = _keys(OPERATOR, m).seal(KEY, "ctl/channel", _query())
    assert proxy.open(KEY, "ctl/channel", msg) == OPERATOR
    forged = _keys(OPERATOR, new_master()).seal(KEY, "ctl/channel", _query())
    with pytest.raises(AuthError, match="bad tag"):
        proxy.open(KEY, "ctl/channel", forged)
    with pytest.raises(AuthError, match="unauthenticated"):
        proxy.open(KEY, "ctl/channel", _query())
    with pytest.raises(AuthError, match="may not publish"):  # an agent is no operator
        _keys("agent-0", m).seal(KEY, "ctl/channel", _query())
    # the proxy's answer is tagged for the operator, which checks it
    reply = proxy.seal(KEY, "ctl/channel/reply", _query())
    assert _keys(OPERATOR, m).open(KEY, "ctl/channel/reply", reply) == "proxy"


def test_the_ledger_refuses_a_replayed_nonce_and_bad_values_take_nothing():
    from agentcomm.protocol.live import ControlError, LiveControl, parse_request
    from agentcomm.wire import RejectKind

    def check(v):
        live_settings(ChannelSettings(), v)

    led = LiveControl()
    with pytest.raises(SettingsError):
        led.take({"loss": 2.0}, "a" * 16, 1, "operator", check)
    assert led.changes == []
    c = led.take({"loss": 0.5}, "b" * 16, 5, "operator", check)
    assert (c.number, c.record(3, 17)["step"]) == (1, 17)
    with pytest.raises(ControlError) as exc:
        led.take({"loss": 0.5}, "b" * 16, 6, "operator", check)
    assert exc.value.kind is RejectKind.REPLAY
    led.take({"latency_ms": 80.0, "loss": 1.0}, "c" * 16, 7, "operator", check)
    assert led.merged() == {"loss": 1.0, "latency_ms": 80.0}
    assert led.from_start() == [(0, {"loss": 0.5}), (0, {"latency_ms": 80.0, "loss": 1.0})]
    for body in ({"op": "drop"}, {"op": "set", "nonce": "x"},
                 {"op": "set", "nonce": "n" * 16}, {"op": "get", "nonce": "n" * 16,
                                                     "values": [1]}):
        with pytest.raises(ControlError):
            parse_request(body)
    assert parse_request({"op": "set", "nonce": "n" * 16, "values": {"gemodel": [0.1, 0.5]}}
                         )[2] == {"gemodel": (0.1, 0.5)}


def test_a_recorded_change_is_what_replay_appends():
    """The /agentcomm/control records of an episode, read back, are the schedule replay runs."""
    from agentcomm.record.reader import Episode
    ep = Episode(3, live=[(2, 0, {"latency_ms": 80.0}), (1, 17, {"loss": 1.0})])
    assert ep.live_changes() == [(17, {"loss": 1.0}), (0, {"latency_ms": 80.0})]
    s = with_live_changes(ChannelSettings(), ep.live_changes())
    assert (s.at_step(16).loss, s.at_step(17).loss, s.at_step(3).latency_ms) == (0.0, 1.0, 80.0)
