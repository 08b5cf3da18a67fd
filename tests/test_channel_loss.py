"""Loss models beyond SPEC's Bernoulli and autocorrelation Gilbert-Elliott (channel/loss.py):
the persistence reading of b, netem's gemodel and its 4-state model.

Statistical checks as in tests/test_channel.py: fixed seeds, and bounds of 6 standard errors
measured *between independent chains* (each chain's mean is one sample), so correlated steps
inside a chain cannot make the bound too tight; a correct rule never fails them, while a wrong
transition probability (e.g. reading r as 1 - r) is off by tens of standard errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.channel import Channel, loss, rules
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, SettingsError

COORD = Topology.coordinator_to_agents(4)
LINK = np.array([[rules.link_key(0xFFFE, 1)]])


def mean_ok(per_chain: np.ndarray, target: float, z: float = 6.0) -> bool:
    """The mean of independent per-chain means is within z standard errors of ``target``."""
    per_chain = np.asarray(per_chain, dtype=np.float64)
    se = per_chain.std(ddof=1) / math.sqrt(per_chain.size)
    return abs(per_chain.mean() - target) <= z * se + 1e-12


def bad_runs(bad: np.ndarray) -> list[np.ndarray]:
    """Per chain: lengths of the runs of True that start and end inside the chain."""
    out = []
    for row in bad:
        edges = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        keep = (starts > 0) & (ends < row.size)
        out.append(ends[keep] - starts[keep])
    return out


def lost_through_channel(settings: ChannelSettings, episodes: int = 200, steps: int = 200,
                         copies: int = 2) -> np.ndarray:
    """(E, L, T, C) loss flags of a channel under ``settings`` (every copy sent)."""
    ch = Channel([settings] * episodes, 42 + np.arange(episodes), COORD, steps, copies, 4)
    e, m = episodes, COORD.n_messages
    out = Outgoing(np.zeros((e, m, 4), np.float32), np.ones((e, m, copies), bool),
                   np.full((e, m, copies), 4, np.int64), np.full((e, m, copies), 32, np.int64))
    reasons = [ch.transmit(t, out).reason for t in range(steps)]
    return np.stack(reasons, axis=2) == rules.DROP_LOSS


# --------------------------------------------------------------- persistence reading of b

@pytest.mark.parametrize("p,b", [(0.4, 0.0), (0.4, 0.9), (0.8, 0.9), (0.2, 0.5)])
def test_persistence_reading_stays_bad_with_probability_b(p, b):
    pi_b, g2b, b2g, p_good, p_bad = loss.persistence_params(p, b)
    assert b2g == pytest.approx(1 - b)
    assert pi_b == pytest.approx((p - 0.02) / 0.93)
    assert g2b / (g2b + b2g) == pytest.approx(pi_b)          # stationarity holds
    assert pi_b * p_bad + (1 - pi_b) * p_good == pytest.approx(p)
    chains, n = 400, 1000
    bad = loss.two_state_chain(np.arange(chains, dtype=np.uint64)[:, None], LINK, n, pi_b, g2b,
                               b2g).reshape(chains, n)
    assert mean_ok(bad.mean(axis=1), pi_b)
    # P(stay Bad) = b, measured as Bad -> Bad transitions over Bad steps, per chain
    stay = (bad[:, :-1] & bad[:, 1:]).sum(axis=1) / np.maximum(bad[:, :-1].sum(axis=1), 1)
    assert mean_ok(stay, b)
    runs = np.concatenate(bad_runs(bad))
    sd = math.sqrt(b) / (1 - b)          # geometric with mean 1 / (1 - b)
    assert abs(runs.mean() - 1 / (1 - b)) < 6 * sd / math.sqrt(runs.size) + 1e-12
    assert loss.mean_bad_run(ChannelSettings(loss=p, burst=b, burst_reading="persistence")) \
        == pytest.approx(1 / (1 - b))


def test_readings_differ_where_the_issue_says():
    """At 80 % loss and b = 0.9 the autocorrelation reading gives Bad runs of about 62 steps,
    the persistence reading 10 (the numbers quoted in the issue and SPEC.md)."""
    auto = ChannelSettings(loss=0.8, burst=0.9)
    pers = ChannelSettings(loss=0.8, burst=0.9, burst_reading="persistence")
    assert loss.mean_bad_run(auto) == pytest.approx(1 / ((1 - (0.78 / 0.93)) * 0.1))
    assert 61 < loss.mean_bad_run(auto) < 63
    assert loss.mean_bad_run(pers) == pytest.approx(10)
    assert loss.stationary_loss(auto) == pytest.approx(0.8)
    assert loss.stationary_loss(pers) == pytest.approx(0.8)


def test_persistence_realised_loss_through_channel():
    s = ChannelSettings(loss=0.4, burst=0.9, burst_reading="persistence")
    lost = lost_through_channel(s)
    per_chain = lost.mean(axis=(2, 3)).reshape(-1)
    assert mean_ok(per_chain, 0.4)


def test_persistence_refuses_an_unreachable_bad_share():
    # b = 0 means a Bad step never follows a Bad step: at most half the steps can be Bad.
    with pytest.raises(SettingsError, match=r"--burst >= 0\.808 or --burst-reading autocorr"):
        ChannelSettings(loss=0.8, burst=0.0, burst_reading="persistence")
    ChannelSettings(loss=0.8, burst=0.81, burst_reading="persistence")
    ChannelSettings(loss=0.4, burst=0.0, burst_reading="persistence")  # pi_B 0.41 < 0.5
    with pytest.raises(SettingsError, match="--burst-reading needs --burst"):
        ChannelSettings(loss=0.4, burst_reading="persistence")
    with pytest.raises(SettingsError, match="--burst-reading 'lag1' is unknown"):
        ChannelSettings(loss=0.4, burst=0.5, burst_reading="lag1")


def test_readings_share_draws_and_autocorrelation_is_unchanged():
    """The autocorrelation reading is the SPEC rule bit for bit (same chain function), and the
    persistence reading at a b where both give the same transitions gives the same chain."""
    seeds = np.arange(50, dtype=np.uint64)[:, None]
    old = rules.gilbert_bad_states(seeds, LINK, 100, 0.4, 0.6)
    pi_b, g2b, b2g, _, _ = rules.gilbert_params(0.4, 0.6)
    new = loss.two_state_chain(seeds, LINK, 100, pi_b, g2b, b2g)
    np.testing.assert_array_equal(old, new)
    # persistence with b = 1 - b2g_auto and the matching g2b is the same chain
    pp = loss.persistence_params(0.4, 1 - float(b2g))
    assert pp[1] == pytest.approx(float(g2b))


# --------------------------------------------------------------------- netem gemodel

@pytest.mark.parametrize("gm", [(0.05, 0.3, 1.0, 0.0), (0.1, 0.1, 0.8, 0.05),
                                (0.3, 0.7, 0.5, 0.1)])
def test_gemodel_chain_and_loss(gm):
    p, r, bad_loss, good_loss = gm
    s = ChannelSettings(gemodel=gm)
    pi_b = p / (p + r)
    assert loss.stationary_loss(s) == pytest.approx(pi_b * bad_loss + (1 - pi_b) * good_loss)
    assert loss.mean_bad_run(s) == pytest.approx(1 / r)
    chains, n = 400, 1000
    bad = loss.two_state_chain(np.arange(chains, dtype=np.uint64)[:, None], LINK, n,
                               *loss.gemodel_params(*gm)[:3]).reshape(chains, n)
    assert mean_ok(bad.mean(axis=1), pi_b)
    go_bad = (~bad[:, :-1] & bad[:, 1:]).sum(axis=1) / np.maximum((~bad[:, :-1]).sum(axis=1), 1)
    go_good = (bad[:, :-1] & ~bad[:, 1:]).sum(axis=1) / np.maximum(bad[:, :-1].sum(axis=1), 1)
    assert mean_ok(go_bad, p) and mean_ok(go_good, r)
    lost = lost_through_channel(s, episodes=100)
    assert mean_ok(lost.mean(axis=(2, 3)).reshape(-1), loss.stationary_loss(s))


def test_gemodel_defaults_and_validation():
    assert ChannelSettings(gemodel=(0.1,)).gemodel == (0.1, 0.9, 1.0, 0.0)
    assert ChannelSettings(gemodel=(0.1, 0.2)).gemodel == (0.1, 0.2, 1.0, 0.0)
    assert ChannelSettings.from_dict({"gemodel": [0.1, 0.2, 0.9, 0.01]}).gemodel == (
        0.1, 0.2, 0.9, 0.01)
    with pytest.raises(SettingsError, match="--gemodel R .* out of range"):
        ChannelSettings(gemodel=(0.1, 1.5))
    with pytest.raises(SettingsError, match="--gemodel takes 1 to 4 fractions"):
        ChannelSettings(gemodel=(0.1, 0.2, 0.3, 0.4, 0.5))
    with pytest.raises(SettingsError, match="defines the loss itself"):
        ChannelSettings(gemodel=(0.1,), loss=0.2)
    with pytest.raises(SettingsError, match="--gemodel or --loss-state, not both"):
        ChannelSettings(gemodel=(0.1,), loss_state=(0.1,))


def test_gemodel_that_never_moves_starts_good():
    lost = lost_through_channel(ChannelSettings(gemodel=(0.0, 0.0, 1.0, 0.0)), episodes=20,
                                steps=30)
    assert not lost.any()


# ------------------------------------------------------------------ netem 4-state model

def _numeric_stationary(p13, p31, p32, p23, p14) -> np.ndarray:
    m = np.array([[1 - p13 - p14, 0, p13, p14],
                  [0, 1 - p23, p23, 0],
                  [p31, p32, 1 - p31 - p32, 0],
                  [1, 0, 0, 0]])
    w, v = np.linalg.eig(m.T)
    pi = np.real(v[:, np.argmin(abs(w - 1))])
    return pi / pi.sum()


STATE_CASES = [(0.05, 0.4, 0.2, 0.6, 0.02), (0.2, 0.5, 0.3, 0.5, 0.1), (0.1, 0.9, 0.0, 1.0, 0.0)]


@pytest.mark.parametrize("probs", STATE_CASES)
def test_four_state_stationary_and_chain(probs):
    pi = loss.four_state_stationary(*probs)
    np.testing.assert_allclose(pi, _numeric_stationary(*probs), atol=1e-12)
    chains, n = 300, 1000
    states = loss.four_state_chain(np.arange(chains, dtype=np.uint64)[:, None], LINK, n,
                                   np.array(probs)).reshape(chains, n)
    for k in range(4):
        assert mean_ok((states == k + 1).mean(axis=1), pi[k]), k
    # runs of state 3 are geometric with mean 1 / (p31 + p32); state 4 always returns to 1
    runs = np.concatenate(bad_runs(states == 3))
    q = probs[1] + probs[2]
    assert abs(runs.mean() - 1 / q) < 6 * math.sqrt(1 - q) / q / math.sqrt(runs.size) + 1e-12
    after4 = states[:, 1:][states[:, :-1] == 4]
    assert (after4 == 1).all()
    # the loss through the channel is pi3 + pi4, and both copies of a step share it
    s = ChannelSettings(loss_state=probs)
    assert loss.stationary_loss(s) == pytest.approx(pi[2] + pi[3])
    lost = lost_through_channel(s, episodes=100)
    assert mean_ok(lost.mean(axis=(2, 3)).reshape(-1), pi[2] + pi[3])
    np.testing.assert_array_equal(lost[..., 0], lost[..., 1])


def test_four_state_with_p13_alone_is_bernoulli():
    s = ChannelSettings(loss_state=(0.3,))
    assert s.loss_state == (0.3, 0.7, 0.0, 1.0, 0.0)
    lost = lost_through_channel(s, episodes=100)[..., 0]
    assert mean_ok(lost.mean(axis=2).reshape(-1), 0.3)
    a, b = lost[:, :, :-1].reshape(-1), lost[:, :, 1:].reshape(-1)
    assert abs(np.corrcoef(a, b)[0, 1]) < 5 / math.sqrt(a.size)   # memoryless across steps


def test_four_state_validation():
    with pytest.raises(SettingsError, match="P13 \\+ P14 .* at most 1"):
        ChannelSettings(loss_state=(0.8, 0.5, 0.0, 1.0, 0.3))
    with pytest.raises(SettingsError, match="--loss-state P31 .* out of range"):
        ChannelSettings(loss_state=(0.1, -0.1))


# ------------------------------------------------------------------------ settings shape

def test_new_fields_are_off_and_absent_by_default():
    d = ChannelSettings(loss=0.4, burst=0.9).to_dict()
    assert set(d) == {"latency_ms", "loss", "burst", "bandwidth", "budget", "async_steps",
                      "stale_steps", "conflict", "step_ms"}
    s = ChannelSettings(gemodel=(0.05, 0.3, 1, 0.95))
    assert ChannelSettings.from_dict(s.to_dict()) == s
    assert s.label() == "gemodel=0.05/0.3/1/0.95"
    assert s.loss_model == "gemodel"
    assert ChannelSettings(loss_state=(0.1,)).loss_model == "4-state"


def test_twin_runs_are_identical():
    for s in (ChannelSettings(gemodel=(0.1, 0.3, 0.9, 0.01)),
              ChannelSettings(loss_state=STATE_CASES[0]),
              ChannelSettings(loss=0.4, burst=0.9, burst_reading="persistence")):
        a = lost_through_channel(s, episodes=10, steps=50)
        b = lost_through_channel(s, episodes=10, steps=50)
        np.testing.assert_array_equal(a, b)
        assert a.any() and not a.all()
