"""netem-style delay models in steps (channel/delay.py): jitter distributions and correlation,
reordering, duplication.  Fixed seeds; bounds of >= 5 standard errors or chi-square at 1e-4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.channel import Channel, delay, rules
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, SettingsError

COORD = Topology.coordinator_to_agents(4)
LINKS = rules.link_key(np.array([0xFFFE] * 4), np.arange(4))
CHI2_1E4 = {3: 21.108, 4: 23.513, 5: 25.745, 6: 27.856, 7: 29.878, 8: 31.828}


def chi2(counts, probs) -> float:
    counts, probs = np.asarray(counts, float), np.asarray(probs, float)
    exp = counts.sum() * probs
    return float(((counts - exp) ** 2 / exp).sum())


@pytest.mark.parametrize("dist", ["normal", "pareto", "paretonormal", "uniform"])
@pytest.mark.parametrize("rho", [0.0, 0.6])
def test_standardised_distributions_have_mean_0_sd_1_and_correlation_rho(dist, rho):
    n_chains, n = 400, 500
    seed = np.uint64(7)
    link = np.arange(n_chains, dtype=np.uint64)[:, None, None]
    step = np.arange(n, dtype=np.uint64)[None, :, None]
    z = delay.ar1(delay.standard_normals(seed, delay.P_JITTER, link, step, np.uint64(0)), rho)
    mix = delay.ar1(delay.standard_normals(seed, 99, link, step, np.uint64(0)), rho)
    x = delay.standardised(dist, z, mix)[..., 0]              # (chains, steps)
    per_chain = x.mean(axis=1)
    se = per_chain.std(ddof=1) / math.sqrt(n_chains)
    assert abs(per_chain.mean()) < 6 * se
    if dist == "pareto":
        # a Pareto(3) sample variance converges too slowly to test (infinite fourth moment):
        # check the exact share below the mean instead, P(x < 1.5) = 1 - 1.5^-3
        below, p = int((x < 0).sum()), 1 - 1.5 ** -3
        assert abs(below - x.size * p) < 6 * math.sqrt(x.size * p * (1 - p) * (1 + rho) /
                                                        (1 - rho))
    else:
        assert abs(x.var() - 1) < (0.1 if dist == "paretonormal" else 0.02)
    r = np.mean([np.corrcoef(row[:-1], row[1:])[0, 1] for row in z[..., 0]])
    assert abs(r - rho) < 0.01
    if dist == "pareto":
        assert x.min() > -1.5 / math.sqrt(0.75) - 1e-9      # bounded below: x >= 1
        assert (x > 4).mean() > 10 * (z > 4).mean()          # a heavy right tail


@pytest.mark.parametrize("dist", ["normal", "uniform", "pareto"])
def test_jitter_steps_follow_the_ceil_of_the_delay_distribution(dist):
    """P(steps = k) = P(k - 1 < (latency + jitter X) / step <= k), from the exact CDF."""
    s = ChannelSettings(latency_ms=100, jitter_ms=40, jitter_dist=dist)
    steps = np.concatenate([delay.jitter_steps(s, seed, LINKS, 200, 2).reshape(-1)
                            for seed in range(42, 92)])
    # X = (ms - 100) / 40, so steps <= k  <=>  X <= k - 2.5
    def cdf(x: float) -> float:
        if dist == "normal":
            return float(delay.normal_cdf(np.array(x)))
        if dist == "uniform":
            return min(1.0, max(0.0, (x / math.sqrt(3) + 1) / 2))
        v = x * math.sqrt(0.75) + 1.5                        # back to Pareto(3) with x_m = 1
        return 0.0 if v < 1 else 1 - v ** -3
    edges = list(range(0, 7))
    probs = [cdf(edges[0] - 2.5)] + [cdf(k - 2.5) - cdf(k - 3.5) for k in edges[1:]]
    probs.append(1 - cdf(edges[-1] - 2.5))
    counts = [(steps == 0).sum()] + [(steps == k).sum() for k in edges[1:]]
    counts.append((steps > edges[-1]).sum())
    keep = np.array(probs) * steps.size > 20
    probs, counts = np.array(probs)[keep], np.array(counts)[keep]
    probs = probs / probs.sum()
    assert counts.sum() >= 0.99 * steps.size
    assert chi2(counts, probs) < CHI2_1E4[len(counts) - 1]


def run(settings, e=50, steps=60, copies=1):
    ch = Channel([settings] * e, 42 + np.arange(e), COORD, steps, copies, 4)
    m = COORD.n_messages
    out = Outgoing(np.ones((e, m, 4), np.float32), np.ones((e, m, copies), bool),
                   np.full((e, m, copies), 4, np.int64), np.full((e, m, copies), 32, np.int64))
    txs, dls = [], []
    for t in range(steps):
        txs.append(ch.transmit(t, out))
        dls.append(ch.deliver(t))
    return ch, txs, dls


def test_jitter_delivers_at_send_plus_delay_and_reorders():
    s = ChannelSettings(latency_ms=80, jitter_ms=60)
    ch, txs, dls = run(s)
    for t, tx in enumerate(txs):
        np.testing.assert_array_equal(tx.arrival, t + ch.delay[:, :, t])
    d = ch.delay[..., 0]
    # delays vary, and a later copy overtakes an earlier one somewhere
    assert len(np.unique(d)) > 3
    assert ((d[:, :, 1:] + 1) < d[:, :, :-1]).any()
    # the newest arrival is handed, older ones due the same step are superseded
    for t, dl in enumerate(dls):
        assert (dl.send_step[dl.present] <= t).all()
        assert (dl.arrived >= dl.present).all()


def test_correlated_jitter_steps_are_correlated_and_twin_runs_identical():
    s = ChannelSettings(latency_ms=200, jitter_ms=80, jitter_corr=0.9)
    a = np.stack([delay.jitter_steps(s, seed, LINKS, 100, 1) for seed in range(42, 62)])
    b = np.stack([delay.jitter_steps(s, seed, LINKS, 100, 1) for seed in range(42, 62)])
    np.testing.assert_array_equal(a, b)
    x = a[..., 0].astype(float)
    r = np.corrcoef(x[..., :-1].reshape(-1), x[..., 1:].reshape(-1))[0, 1]
    assert r > 0.75
    s0 = ChannelSettings(latency_ms=200, jitter_ms=80)
    x0 = np.stack([delay.jitter_steps(s0, seed, LINKS, 100, 1) for seed in range(42, 62)])
    x0 = x0[..., 0].astype(float)
    assert abs(np.corrcoef(x0[..., :-1].reshape(-1), x0[..., 1:].reshape(-1))[0, 1]) < 0.05


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_reorder_sends_a_fraction_at_once(p):
    ch, _, _ = run(ChannelSettings(latency_ms=120, reorder=p))
    d = ch.delay
    assert set(np.unique(d)) == {0, 3}
    n = d.size
    assert abs((d == 0).sum() - n * p) <= 4.5 * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("dup,lossp", [(0.3, 0.0), (0.5, 0.4)])
def test_duplicates_arrive_as_second_instances_with_their_own_loss(dup, lossp):
    s = ChannelSettings(duplicate=dup, loss=lossp)
    _, txs, dls = run(s, e=100, steps=50)
    arrived = sum(int(dl.arrived.sum()) for dl in dls)
    originals = sum(int((tx.reason == rules.IN_FLIGHT).sum()) for tx in txs)
    n = 100 * 4 * 50
    extra = arrived - originals
    q = dup * (1 - lossp)
    assert abs(extra - n * q) <= 4.5 * math.sqrt(n * q * (1 - q))
    # a duplicate of a lost copy still arrives: some links hand a copy whose original was lost
    if lossp:
        handed_lost = sum(int((dl.present & (tx.reason[..., 0] == rules.DROP_LOSS)).sum())
                          for tx, dl in zip(txs, dls, strict=True))
        assert handed_lost > 0
    # both instances are due the same step without delays: one is handed, one superseded
    for dl in dls:
        assert (dl.discarded == dl.arrived - dl.present).all()


def test_duplicates_with_jitter_can_arrive_at_other_steps():
    s = ChannelSettings(latency_ms=80, jitter_ms=60, duplicate=1.0)
    _, txs, dls = run(s, e=20, steps=40)
    handed = [dl.send_step[dl.present] for dl in dls]
    # some copy is handed at two different steps (its two instances)
    seen = {}
    twice = 0
    for t, dl in enumerate(dls):
        for e_, li in zip(*np.nonzero(dl.present), strict=True):
            key = (e_, li, int(dl.send_step[e_, li]))
            if key in seen and seen[key] != t:
                twice += 1
            seen[key] = t
    assert twice > 0 and len(handed) == 40


def test_delay_model_validation():
    with pytest.raises(SettingsError, match="--reorder .* needs --latency-ms or --jitter-ms"):
        ChannelSettings(reorder=0.1)
    with pytest.raises(SettingsError, match="--jitter-dist 'gamma' is unknown"):
        ChannelSettings(jitter_ms=10, jitter_dist="gamma")
    with pytest.raises(SettingsError, match="--jitter-corr 1.0 is out of range"):
        ChannelSettings(jitter_ms=10, jitter_corr=1.0)
    assert "jitter_ms" not in ChannelSettings().to_dict()
