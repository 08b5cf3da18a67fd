"""D6 read per message (``conflict_mode="message"``, channel/conflict.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.channel import Channel, conflict
from agentcomm.core import Outgoing, Topology
from agentcomm.methods import make_method
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.tasks import make_task

COORD = Topology.coordinator_to_agents(4)
D = 400


def one_hot_steps(e: int, m: int, t: int, cell_of=lambda i, t: (7 * i + 3 * t) % D):
    content = np.zeros((e, m, D), np.float32)
    for i in range(m):
        content[:, i, cell_of(i, t)] = 1.0
    return content


def run_channel(settings, e=100, steps=50, copies=1, content_fn=one_hot_steps, topo=COORD):
    ch = Channel(settings if isinstance(settings, list) else [settings] * e, 42 + np.arange(e),
                 topo, steps, copies, D)
    deliveries, sent = [], []
    for t in range(steps):
        c = content_fn(e, topo.n_messages, t)
        out = Outgoing(c, np.ones((e, topo.n_messages, copies), bool),
                       np.full((e, topo.n_messages, copies), D, np.int64),
                       np.full((e, topo.n_messages, copies), 32, np.int64))
        ch.transmit(t, out)
        deliveries.append(ch.deliver(t))
        sent.append(c)
    return deliveries, sent


def test_rule_moves_every_positive_to_another_cell_or_adds_as_many_false_positives():
    n = 2000
    content = np.zeros((n, D), np.float32)
    rows = np.arange(n)
    content[rows, rows % D] = 0.75
    content[rows, (rows + 5) % D] = 0.5
    out = conflict.corrupt_rows(content, np.full(n, D), np.full(n, 42), np.full(n, 7),
                                rows, np.zeros(n))
    orig = content > 0
    added = (out[orig].reshape(n, 2) == content[orig].reshape(n, 2)).all(axis=1)
    moved = ~added
    # a moved positive never stays: an original cell keeps a value only if the *other*
    # positive landed there (then it holds that one's value)
    kept_own = out[orig].reshape(n, 2) == content[orig].reshape(n, 2)
    assert not kept_own[moved].all(axis=1).any()
    assert (out[moved][:, :] > 0).sum(axis=1).max() <= 2
    # the kind is a fair draw: binomial bound at 4.5 sigma
    assert abs(moved.sum() - n / 2) <= 4.5 * math.sqrt(n / 4)
    for r in np.flatnonzero(moved)[:200]:
        vals = out[r][out[r] > 0]
        assert set(vals.tolist()) <= {0.75, 0.5} and vals.size in (1, 2)  # 1 if they collide
    for r in np.flatnonzero(added)[:200]:
        extra = (out[r] > 0) & ~orig[r]
        assert 1 <= extra.sum() <= 2 and (out[r][extra] == 0.75).all()  # own magnitude


def test_rule_on_an_all_zero_copy_adds_one_full_scale_false_positive_inside_kept():
    n = 500
    out = conflict.corrupt_rows(np.zeros((n, D), np.float32), np.full(n, 100), np.full(n, 1),
                                np.full(n, 2), np.arange(n), np.zeros(n))
    assert ((out > 0).sum(axis=1) == 1).all()
    assert (out.max(axis=1) == 1.0).all()
    assert not out[:, 100:].any()                                 # truncated cells untouched


@pytest.mark.parametrize("p", [0.04, 0.2, 0.4])
def test_fraction_of_corrupted_messages_is_sigma(p):
    e, steps = 100, 50
    dl, sent = run_channel(ChannelSettings(conflict=p, conflict_mode="message"), e, steps)
    changed = sum(int((d.content != c).any(axis=-1).sum()) for d, c in zip(dl, sent,
                                                                         strict=True))
    n = e * 4 * steps
    # a displaced or added positive always changes the copy, so changed copies = hit copies
    assert abs(changed - n * p) <= 4.5 * math.sqrt(n * p * (1 - p))


def test_nav_does_not_collapse_at_4_percent_per_message():
    """Per element, 4 % puts ~16 false positives beside a one-hot directive (NAV collapses);
    per message, 4 % of directives are wrong or tied, so NAV stays near its clean level."""
    task, method = make_task("nav"), make_method("full")
    seeds = 42 + np.arange(20)
    score = {}
    for mode in ("element", "message"):
        s = [ChannelSettings(conflict=0.04, conflict_mode=mode)] * 20
        score[mode] = run_batch(task, method, s, seeds).scores["performance"].mean()
    clean = run_batch(task, method, [ChannelSettings()] * 20, seeds).scores["performance"].mean()
    silent = run_batch(task, make_method("no-comm"), [ChannelSettings()] * 20,
                       seeds).scores["performance"].mean()
    assert score["element"] < silent + 15
    assert score["message"] > clean - 25 > silent + 30


def test_stale_repeat_carries_the_same_corruption_and_batches_mix_modes():
    s_msg = ChannelSettings(conflict=0.3, conflict_mode="message", stale_steps=3)
    s_el = ChannelSettings(conflict=0.3, stale_steps=3)
    mixed, _ = run_channel([s_msg, s_el] * 10, e=20, steps=30)
    alone_msg, _ = run_channel([s_msg] * 20, e=20, steps=30)
    alone_el, _ = run_channel([s_el] * 20, e=20, steps=30)
    # a mixed batch equals each mode run alone, row for row (same seeds: 42 + index)
    for a, m_, el in zip(mixed, alone_msg, alone_el, strict=True):
        np.testing.assert_array_equal(a.content[0::2], m_.content[0::2])
        np.testing.assert_array_equal(a.content[1::2], el.content[1::2])
    # stale repeats hand the remembered copy with its corruption unchanged
    for t in range(1, 30):
        prev, cur = alone_msg[t - 1], alone_msg[t]
        same = cur.stale & prev.present & (cur.send_step == prev.send_step)
        np.testing.assert_array_equal(cur.content[same], prev.content[same])


def test_conflict_mode_validation_and_default():
    assert ChannelSettings().conflict_mode == "element"
    assert "conflict_mode" not in ChannelSettings(conflict=0.1).to_dict()
    with pytest.raises(SettingsError, match="--conflict-mode 'copy' is unknown"):
        ChannelSettings(conflict=0.1, conflict_mode="copy")
