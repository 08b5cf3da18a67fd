"""Shared-medium contention (issue 14): the MAC models against their textbook throughput, and
the channel, the benchmark and the lockstep protocol with contention on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.channel.contention import (
    MACS,
    aloha_throughput,
    collisions,
    csma_throughput,
)
from agentcomm.channel.rules import DROP_COLLISION, link_key
from agentcomm.methods import make_method
from agentcomm.protocol.lockstep import EpisodeSpec, run_episode_in_memory
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.tasks import make_task

SLOTS = 2000
STEPS = 40


def _measured_throughput(mac: str, g: float, a: float = 0.01) -> tuple[float, float]:
    """Mean and standard error over STEPS steps of successes per packet time, with
    n = G * SLOTS copies contending in one episode (one copy per link)."""
    n = int(round(g * SLOTS))
    links = link_key(np.zeros(n, np.int64), np.arange(n))
    contend = np.ones((1, n, 1), dtype=bool)
    per_step = []
    for t in range(STEPS):
        hit = collisions(np.array([7]), links, t, contend, np.array([MACS[mac]]),
                         np.array([SLOTS]), np.array([a]))
        per_step.append((n - hit.sum()) / SLOTS)
    s = np.array(per_step)
    return float(s.mean()), float(s.std(ddof=1) / math.sqrt(STEPS))


@pytest.mark.parametrize("g", [0.25, 0.5, 1.0, 1.5, 2.0, 3.0])
def test_slotted_aloha_throughput_is_g_exp_minus_g(g):
    """Collisions are simulated (each copy picks a slot); the throughput that emerges must be
    S = G e^-G within 4 standard errors (and the finite-slot exact value, which it tends to)."""
    mean, se = _measured_throughput("aloha", g)
    n = round(g * SLOTS)
    exact = n / SLOTS * (1 - 1 / SLOTS) ** (n - 1)
    assert abs(exact - aloha_throughput(g)) < 1e-3
    assert abs(mean - exact) < 4 * se + 1e-9, (g, mean, exact, se)
    assert abs(mean - aloha_throughput(g)) < 4 * se + 1e-3


def test_slotted_aloha_peaks_at_one_over_e_at_g_one():
    s = {g: _measured_throughput("aloha", g)[0] for g in (0.75, 1.0, 1.25)}
    assert s[1.0] > s[0.75] and s[1.0] > s[1.25]
    mean, se = _measured_throughput("aloha", 1.0)
    assert abs(mean - 1 / math.e) < 4 * se + 1e-3
    grid = np.linspace(0.01, 5, 50_000)
    assert grid[np.argmax(aloha_throughput(grid))] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("a", [0.01, 0.1])
@pytest.mark.parametrize("g", [0.5, 1.0, 3.0, 8.0])
def test_nonpersistent_csma_follows_kleinrock_tobagi(a, g):
    mean, se = _measured_throughput("csma", g, a)
    assert abs(mean - float(csma_throughput(g, a))) < 4 * se + 2e-3, (a, g, mean)


def test_kleinrock_tobagi_curve_has_its_published_capacity():
    """Non-persistent CSMA's capacity (max S): about 0.815 at a = 0.01, 0.515 at a = 0.1."""
    g = np.linspace(0.01, 100, 200_000)
    assert csma_throughput(g, 0.01).max() == pytest.approx(0.815, abs=2e-3)
    assert csma_throughput(g, 0.1).max() == pytest.approx(0.515, abs=2e-3)
    assert csma_throughput(g, 0.01).max() > aloha_throughput(g).max()


def test_a_lone_copy_never_collides_and_more_copies_cost():
    task, seeds = make_task("nav", n_agents=1), np.arange(42, 62)
    for mac in ("aloha", "csma"):
        ch = [ChannelSettings(contention=mac)] * len(seeds)
        lone = run_batch(task, make_method("full"), ch, seeds, trace=True)
        assert not (lone.trace["reason"] == DROP_COLLISION).any()
        many = run_batch(task, make_method("adaptive"), ch, seeds, trace=True)
        assert (many.trace["reason"] == DROP_COLLISION).any()


@pytest.mark.parametrize("mac", ["aloha", "csma"])
def test_contention_is_deterministic_and_batch_invariant(mac):
    task, seeds = make_task("search"), np.arange(42, 48)
    ch = ChannelSettings(contention=mac, loss=0.2, slots=6)
    a = run_batch(task, make_method("resilient"), [ch] * 6, seeds)
    b = run_batch(task, make_method("resilient"), [ch] * 6, seeds)
    assert np.array_equal(a.scores["performance"], b.scores["performance"])
    # mixed batch: contention and clean episodes side by side
    mixed = run_batch(task, make_method("resilient"), [ch, ChannelSettings()] * 3, seeds)
    assert np.array_equal(mixed.scores["performance"][::2], a.scores["performance"][::2])
    clean = run_batch(task, make_method("resilient"), [ChannelSettings()] * 6, seeds)
    assert np.array_equal(mixed.scores["performance"][1::2], clean.scores["performance"][1::2])


@pytest.mark.parametrize("mac", ["aloha", "csma"])
@pytest.mark.parametrize("task", ["cp", "nav"])
def test_lockstep_protocol_equals_in_process_under_contention(mac, task):
    ch = ChannelSettings(contention=mac, loss=0.1, slots=10)
    seeds = [42, 43]
    for method in ("full", "resilient"):
        ref = run_batch(make_task(task), make_method(method), [ch] * 2, seeds)
        for j, seed in enumerate(seeds):
            spec = EpisodeSpec(episode=j, seed=seed, task=task, n_agents=4, method=method,
                               settings=ch)
            scores, load = run_episode_in_memory(spec)
            assert scores["performance"] == ref.scores["performance"][j]
            assert load["messages"] / load["n_steps"] == ref.messages_per_step[j]


def test_contention_settings():
    assert "contention" not in ChannelSettings().to_dict()
    ch = ChannelSettings(contention="csma", csma_a=0.1, slots=4)
    assert ChannelSettings.from_dict(ch.to_dict()) == ch
    assert ch.label() == "contention=csma,slots=4,csma_a=0.1"
    for bad in (dict(contention="tdma"), dict(slots=4), dict(contention="aloha", csma_a=0.1),
                dict(contention="aloha", slots=0)):
        with pytest.raises(SettingsError):
            ChannelSettings(**bad)
