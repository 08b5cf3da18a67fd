"""The in-process speed paths of issue 14 decide exactly what the paths they replace decided.

Arrivals noted by arrival step at transmit (``Channel._take_arrivals``) against the window
scan every deliver (``_scan_arrivals``, still used with duplication and schedules); the row
helpers of agentcomm.rows against the numpy expressions they stand for.  Seeded, so every run
checks the same cases; the golden sweep digest of tests/test_bench.py covers the whole.
"""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.channel import Channel
from agentcomm.core import Outgoing, Topology
from agentcomm.rows import copy_rows, weighted_max
from agentcomm.settings import ChannelSettings

CASES = [
    ChannelSettings(latency_ms=120, async_steps=3, loss=0.3),
    ChannelSettings(jitter_ms=90, reorder=0.3, loss=0.1),
    ChannelSettings(rate_bps=200_000, queue_bytes=6000, latency_ms=40),
    ChannelSettings(stale_steps=3, async_steps=2),
    ChannelSettings(bandwidth=0.95, async_steps=4, conflict=0.2),
]


def _deliveries(settings: list[ChannelSettings], noted: bool, steps: int = 25):
    topo = Topology.all_to_all(4)
    e, copies, dim = len(settings), 2, 40
    ch = Channel(settings, np.arange(e) + 7, topo, steps, copies, dim)
    assert ch._due_on
    ch._due_on = noted
    rng = np.random.default_rng(3)
    out = []
    for t in range(steps):
        m = topo.n_messages
        sent = rng.random((e, m, copies)) < 0.8
        content = (rng.random((e, m, dim)) < 0.2).astype(np.float32)
        ch.transmit(t, Outgoing(content=content, sent=sent,
                                n=np.full((e, m, copies), dim, np.int64),
                                bits=np.full((e, m, copies), 32, np.int64)))
        out.append(ch.deliver(t))
    return out


@pytest.mark.parametrize("mixed", [False, True])
def test_noted_arrivals_equal_the_window_scan(mixed):
    settings = CASES if mixed else [CASES[0]] * 3
    noted, scanned = _deliveries(list(settings), True), _deliveries(list(settings), False)
    handed = 0
    for a, b in zip(noted, scanned, strict=True):
        for field in ("present", "send_step", "copy", "stale", "kept", "arrived", "discarded",
                      "content"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        handed += int(a.present.sum())
    assert handed > 100  # the case really delivers (and delays) copies


def test_copy_rows_equals_boolean_assignment():
    rng = np.random.default_rng(5)
    for frac in (0.0, 0.4, 1.0):
        dst = rng.random((6, 4, 3, 10)).astype(np.float32)
        src = rng.random((6, 4, 3, 10)).astype(np.float32)
        mask = rng.random((6, 4, 3)) < frac
        want = dst.copy()
        want[mask] = src[mask]
        copy_rows(dst, src, mask)
        np.testing.assert_array_equal(dst, want)
    # a non-contiguous destination is written through, not through a reshaped copy
    base = np.zeros((6, 8, 10), np.float32)
    view = base[:, ::2]
    mask = rng.random((6, 4)) < 0.5
    src = np.ones((6, 4, 10), np.float32)
    copy_rows(view, src, mask)
    assert base[:, ::2][mask].all() and not base[:, ::2][~mask].any()


def test_weighted_max_equals_the_broadcast_expression():
    rng = np.random.default_rng(6)
    for k in (1, 3, 7):
        w = rng.random((5, 4, k)).astype(np.float32)
        content = rng.random((5, 4, k, 30)).astype(np.float32)
        content[content < 0.5] = 0
        got = weighted_max(w, content)
        want = (w[..., None] * content).max(axis=2)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
