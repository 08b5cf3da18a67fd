"""The bridge's per-sample rule (agentcomm/protocol/relay.py) in virtual time: every decision
is the channel's own rule at (seed, link, sample index), chains are exact across their
doubling, the rate queue follows the injected clock, groups compose in series."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.channel import delay as delay_model
from agentcomm.channel import loss as loss_model
from agentcomm.channel import rules
from agentcomm.draws import uniform
from agentcomm.protocol.relay import (
    A_TO_B,
    B_TO_A,
    Relay,
    RelayError,
    RuleGroup,
    decisions_for,
    link_id,
)
from agentcomm.settings import ChannelSettings, ScheduleChange


def prefix_match(rule: str, key: str) -> bool:
    """Stand-in for Zenoh's matching: 'x/**' matches x and everything under it."""
    return key == rule or (rule.endswith("/**") and (key + "/").startswith(rule[:-2]))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_bernoulli_is_the_channel_rule_at_the_sample_index():
    g = [RuleGroup("data/**", ChannelSettings(loss=0.3))]
    ds = decisions_for(g, 11, prefix_match, A_TO_B, "data/x", [10] * 3000)
    link = link_id(A_TO_B, 0, "data/x")
    n = np.arange(3000, dtype=np.uint64)
    want = rules.loss_drops(np.uint64(11), np.uint64(link), n, np.uint64(0), 0.3)
    got = np.array([not d.delivered for d in ds])
    assert (got == want).all()
    assert [d.index for d in ds] == list(range(3000))
    assert 0.25 < got.mean() < 0.35          # seeded: a fixed number, not a chance
    twin = decisions_for(g, 11, prefix_match, A_TO_B, "data/x", [10] * 3000)
    assert twin == ds
    other = decisions_for(g, 11, prefix_match, A_TO_B, "data/y", [10] * 3000)
    back = decisions_for(g, 11, prefix_match, B_TO_A, "data/x", [10] * 3000)
    assert [d.reason for d in other] != [d.reason for d in ds]
    assert [d.reason for d in back] != [d.reason for d in ds]


@pytest.mark.parametrize("settings", [
    ChannelSettings(loss=0.3, burst=0.9),
    ChannelSettings(loss=0.3, burst=0.6, burst_reading="persistence"),
    ChannelSettings(gemodel=(0.05, 0.3, 1.0, 0.0)),
    ChannelSettings(loss_state=(0.05, 0.3, 0.2, 0.3, 0.01)),
])
def test_chains_match_one_shot_computation_across_the_doubling(settings):
    n = 5000                                  # past the 1024, 2048, 4096 recomputations
    g = [RuleGroup("data/**", settings)]
    ds = decisions_for(g, 5, prefix_match, A_TO_B, "data/x", [1] * n)
    link = np.uint64(link_id(A_TO_B, 0, "data/x"))
    seed = np.uint64(5)
    two = loss_model.two_state_params(settings)
    if two is not None:
        pi_b, g2b, b2g, p_good, p_bad = two
        bad = loss_model.two_state_chain(seed, link, n, pi_b, g2b, b2g)
        p = np.where(bad, p_bad, p_good)
    else:
        states = loss_model.four_state_chain(seed, link, n, np.asarray(settings.loss_state))
        p = np.isin(states, (loss_model.BURST_LOST, loss_model.GAP_LOST)).astype(float)
    want = rules.loss_drops(seed, link, np.arange(n, dtype=np.uint64), np.uint64(0), p)
    got = np.array([not d.delivered for d in ds])
    assert (got == want).all()
    # the stream has the model's mean loss and bursts (seeded, so these are fixed numbers)
    assert abs(got.mean() - loss_model.stationary_loss(settings)) < 0.08


def test_bursts_are_longer_than_bernoulli_at_the_same_loss():
    def mean_run(drops):
        runs, cur = [], 0
        for d in drops:
            if d:
                cur += 1
            elif cur:
                runs.append(cur)
                cur = 0
        return np.mean(runs)
    ge = decisions_for([RuleGroup("k", ChannelSettings(loss=0.3, burst=0.9))], 1, prefix_match,
                       A_TO_B, "k", [1] * 5000)
    be = decisions_for([RuleGroup("k", ChannelSettings(loss=0.3))], 1, prefix_match,
                       A_TO_B, "k", [1] * 5000)
    assert mean_run([not d.delivered for d in ge]) > 2 * mean_run([not d.delivered for d in be])


def test_latency_and_jitter_are_delay_models_draws_in_ms():
    s = ChannelSettings(latency_ms=80.0, jitter_ms=20.0, jitter_corr=0.5)
    ds = decisions_for([RuleGroup("k", s)], 3, prefix_match, A_TO_B, "k", [1] * 1500)
    link = np.uint64(link_id(A_TO_B, 0, "k"))
    step = np.arange(1500, dtype=np.uint64)[:, None]
    z = delay_model.ar1(delay_model.standard_normals(np.uint64(3), delay_model.P_JITTER, link,
                                                     step, np.uint64(0)), 0.5)[:, 0]
    want = np.maximum(0.0, 80.0 + 20.0 * z)
    got = np.array([d.delay_ms for d in ds])
    assert np.allclose(got, want)
    assert all(d.delivered for d in ds)
    fixed = decisions_for([RuleGroup("k", ChannelSettings(latency_ms=80.0))], 3, prefix_match,
                          A_TO_B, "k", [1] * 10)
    assert {d.delay_ms for d in fixed} == {80.0}


def test_reorder_sends_at_once_with_the_reorder_draw():
    s = ChannelSettings(latency_ms=50.0, reorder=0.25)
    ds = decisions_for([RuleGroup("k", s)], 9, prefix_match, A_TO_B, "k", [1] * 400)
    link = np.uint64(link_id(A_TO_B, 0, "k"))
    u = uniform(np.uint64(9), delay_model.P_REORDER, link, np.arange(400, dtype=np.uint64),
                np.uint64(0))
    assert [d.delay_ms for d in ds] == [0.0 if x < 0.25 else 50.0 for x in u]


def test_rate_queue_in_virtual_time():
    clock = Clock()
    # 8 000 bit/s: a 100-byte sample takes 100 ms; the queue holds 250 bytes
    s = ChannelSettings(rate_bps=8000.0, queue_bytes=250)
    relay = Relay([RuleGroup("k", s)], 0, prefix_match, clock)
    first = [relay.decide(A_TO_B, "k", 100) for _ in range(3)]
    assert [d.reason for d in first] == ["delivered", "delivered", "queue"]
    assert first[0].queue_ms == pytest.approx(99.0, abs=1.0)   # leaves in its 100th ms step
    assert first[1].queue_ms == pytest.approx(199.0, abs=1.0)
    clock.t += 0.150                                            # 150 ms later: 50 ms left
    d = relay.decide(A_TO_B, "k", 100)
    assert d.delivered and d.queue_ms == pytest.approx(149.0, abs=1.0)
    clock.t += 10.0                                             # long idle: empty again
    d = relay.decide(A_TO_B, "k", 100)
    assert d.delivered and d.queue_ms == pytest.approx(99.0, abs=1.0)
    # the other direction has its own queue
    assert relay.decide(B_TO_A, "k", 100).queue_ms == pytest.approx(99.0, abs=1.0)


def test_trace_capacity_drives_the_queue():
    clock = Clock()
    # one 1500-byte opportunity every 10 ms: 1.2 Mbit/s
    s = ChannelSettings(trace_up=tuple(range(10, 1001, 10)))
    relay = Relay([RuleGroup("k", s)], 0, prefix_match, clock)
    waits = [relay.decide(A_TO_B, "k", 1500).queue_ms for _ in range(5)]
    assert waits == sorted(waits) and waits[-1] - waits[0] == pytest.approx(40.0, abs=1.0)
    # B->A uses trace_down, absent here: unlimited
    assert relay.decide(B_TO_A, "k", 1500).queue_ms == 0.0


def test_groups_apply_in_series_and_unmatched_keys_pass_or_block():
    groups = [RuleGroup("robot/**", ChannelSettings(latency_ms=80.0)),
              RuleGroup("robot/camera/**", ChannelSettings(latency_ms=20.0, loss=0.5))]
    relay = Relay(groups, 2, prefix_match, Clock())
    d = relay.decide(A_TO_B, "robot/odom", 10)
    assert d.groups == (0,) and d.delay_ms == 80.0
    cam = [relay.decide(A_TO_B, "robot/camera/img", 10) for _ in range(200)]
    assert {c.groups for c in cam} == {(0, 1)}
    assert {c.delay_ms for c in cam if c.delivered} == {100.0}
    assert 60 < sum(not c.delivered for c in cam) < 140
    assert relay.decide(A_TO_B, "other", 1).reason == "delivered"
    blocked = Relay(groups, 2, prefix_match, Clock(), unmatched="block")
    assert blocked.decide(A_TO_B, "other", 1).reason == "blocked"
    assert blocked.decide(A_TO_B, "robot/odom", 1).reason == "delivered"


def test_schedule_follows_the_injected_clock():
    clock = Clock()
    s = ChannelSettings(step_ms=100.0, schedule=(ScheduleChange(10, 14, (("loss", 1.0),)),))
    relay = Relay([RuleGroup("k", s)], 0, prefix_match, clock)
    assert relay.decide(A_TO_B, "k", 1).delivered
    clock.t += 1.05                                             # step 10: the outage
    assert [relay.decide(A_TO_B, "k", 1).reason for _ in range(5)] == ["loss"] * 5
    clock.t += 0.5                                              # step 15: over
    assert relay.decide(A_TO_B, "k", 1).delivered


def test_rules_an_opaque_bridge_cannot_apply_are_refused():
    with pytest.raises(RelayError, match="--duplicate"):
        RuleGroup("k", ChannelSettings(duplicate=0.1))
    with pytest.raises(RelayError, match="--conflict"):
        RuleGroup("k", ChannelSettings(conflict=0.1))
    with pytest.raises(RelayError, match="unmatched"):
        Relay([], 0, prefix_match, Clock(), unmatched="drop")
