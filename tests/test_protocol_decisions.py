"""Decision reports (issue 12): framing, packing, and the proxy's checks, without a network."""

from __future__ import annotations

import re

import msgpack
import numpy as np
import pytest

from agentcomm.protocol.auth import Route, route
from agentcomm.protocol.codec import pack_array
from agentcomm.protocol.decisions import (
    AgentDecisions,
    DecisionLog,
    agent_row,
    agent_values,
    coordinator_cells,
    report_rows,
    unpack_report,
)
from agentcomm.protocol.lockstep import EpisodeSpec
from agentcomm.roles.proxy import Reported
from agentcomm.settings import ChannelSettings
from agentcomm.wire import COORDINATOR, RejectKind, WireError


def _wire(body: dict) -> dict:
    """The body as a receiver gets it (msgpack both ways)."""
    return msgpack.unpackb(msgpack.packb(body, use_bin_type=True), raw=False)


def test_a_log_frames_steps_and_flushes_the_last_step():
    log = DecisionLog(n_steps=20, per_report=8)
    bodies = []
    for t in range(20):
        bodies += log.add(t, [t, -t])
    assert [b["t0"] for b in bodies] == [0, 8, 16]
    reps = [unpack_report(_wire(b), 2) for b in bodies]
    assert [len(r.values) for r in reps] == [8, 8, 4]
    assert np.concatenate([r.values for r in reps]).tolist() == [[t, -t] for t in range(20)]
    assert log.take() is None


def test_a_gap_sends_what_was_gathered_first():
    log = DecisionLog(n_steps=50, per_report=16)
    assert log.add(0, [1]) == [] and log.add(1, [2]) == []
    out = log.add(5, [3])  # steps 2..4 never acted (cannot happen in lockstep)
    assert [(b["t0"], unpack_report(b, 1).values.tolist()) for b in out] == [(0, [[1], [2]])]
    assert unpack_report(log.take(), 1).t0 == 5


def test_report_rows_are_the_in_process_rows():
    log = DecisionLog(n_steps=2)
    body = log.add(0, [12, 3]) + log.add(1, [-1, 4])
    rows = report_rows("nav", 2, unpack_report(_wire(body[0]), 2), [])
    assert rows == [(0, {"node": 2, "role": "agent", "directive": 12, "move": 3}),
                    (1, {"node": 2, "role": "agent", "directive": -1, "move": 4})]
    log = DecisionLog(n_steps=1)
    rep = unpack_report(_wire(log.add(0, [7, -1])[0]), 2)
    assert report_rows("nav", COORDINATOR, rep, [0, 1]) == [(0, {
        "node": COORDINATOR, "role": "coordinator",
        "directives": [{"agent": 0, "cell": 7}, {"agent": 1, "cell": -1}]})]
    assert agent_row("cp", 1, [3, 2, 5]) == {"node": 1, "role": "agent", "own": 3,
                                              "received": 2, "fused": 5}


def test_agent_values_match_the_batch_over_agents():
    rng = np.random.default_rng(3)
    received = (rng.random((2, 4, 400)) > 0.999).astype(np.float32)
    received[0, 1] = 0.0
    received[0, 1, [5, 9]] = 1.0  # a tie: broken by the seeded draw per (seed, agent, step)
    actions = rng.integers(0, 5, (2, 4, 1)).astype(np.float32)
    obs = rng.random((2, 4, 2))
    seeds = np.array([42, 43])
    batch = agent_values("nav", obs, received, actions, seeds, np.arange(4), 7)
    for e in range(2):
        for k in range(4):
            one = AgentDecisions("nav", 50, int(seeds[e]), k, per_report=1)
            assert one.acted(7, actions[e, k]) == []  # nothing decoded at that step
            one.decoded(7, obs[e, k], received[e, k][None, None])
            (body,) = one.acted(7, actions[e, k])
            rep = unpack_report(_wire(body), 2)
            assert rep.t0 == 7 and rep.values.tolist() == [batch[e, k].tolist()]
    assert batch[0, 1, 0] in (5, 9)
    assert (batch[..., 1] == actions[..., 0]).all()


def test_coordinator_cells_need_the_threshold():
    content = np.zeros((3, 10), np.float32)
    content[0, 4] = 1.0
    content[1, 2] = 0.4  # below DIRECTIVE_THRESHOLD: no directive
    assert coordinator_cells(content).tolist() == [4, -1, -1]
    assert coordinator_cells(np.zeros((2, 0))).tolist() == [-1, -1]


@pytest.mark.parametrize("body, why", [
    ([1, 2], "expected a map"),
    ({"t0": -1, "v": pack_array(np.zeros((1, 2), np.int32))}, "first step"),
    ({"t0": "0", "v": pack_array(np.zeros((1, 2), np.int32))}, "first step"),
    ({"t0": 0, "v": pack_array(np.zeros((1, 3), np.int32))}, "expected (steps, 2) int32"),
    ({"t0": 0, "v": pack_array(np.zeros((1, 2), np.int64))}, "int32"),
    ({"t0": 0, "v": pack_array(np.zeros((0, 2), np.int32))}, "int32"),
    ({"t0": 0, "v": ["<i4", [1, 2], b"\0" * 4]}, "needs 8 bytes"),
    ({"t0": 0}, "expected [dtype, shape, bytes]"),
])
def test_malformed_reports_are_refused(body, why):
    with pytest.raises(WireError, match=re.escape(why)):
        unpack_report(_wire(body), 2)


def _spec(task: str) -> EpisodeSpec:
    return EpisodeSpec(episode=0, seed=42, task=task, n_agents=4, method="full",
                       settings=ChannelSettings())


def test_the_proxy_takes_reports_in_step_order_and_knows_what_is_missing():
    r = Reported.of(_spec("nav"))
    assert sorted(r.next) == [0, 1, 2, 3, COORDINATOR] and r.missing == 5 * 50
    log = DecisionLog(50)
    bodies = [b for t in range(50) for b in log.add(t, [t, 4])]
    rows = r.take(0, _wire(bodies[0]))
    assert [s for s, _ in rows] == list(range(16)) and r.missing == 5 * 50 - 16
    with pytest.raises(Exception, match="replayed") as exc:
        r.take(0, _wire(bodies[0]))  # the same steps again
    assert exc.value.kind is RejectKind.REPLAY
    with pytest.raises(Exception, match="expected from step 16"):
        r.take(0, _wire(bodies[2]))  # a report skipped
    for b in bodies[1:]:
        r.take(0, _wire(b))
    assert r.next[0] == 50
    with pytest.raises(Exception, match="does not report") as exc:
        r.take(7, _wire(bodies[0]))
    assert exc.value.kind is RejectKind.SPOOFED_SENDER
    cp = Reported.of(_spec("cp"))
    assert sorted(cp.next) == [0, 1, 2, 3] and cp.missing == 4 * 20  # no coordinator


def test_only_the_node_itself_may_report_and_only_to_the_proxy():
    assert route("ctl/decisions/3") == Route("agent-3", ("proxy",))
    assert route("ctl/decisions/coordinator") == Route("coordinator", ("proxy",))
