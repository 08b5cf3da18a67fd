"""The in-process speed paths of issue 14 decide exactly what the paths they replace decided.

Arrivals noted by arrival step at transmit (``Channel._take_arrivals``) against the window
scan every deliver (``_scan_arrivals``, still used with duplication and schedules); the row
helpers of agentcomm.rows against the numpy expressions they stand for.  Seeded, so every run
checks the same cases; the golden sweep digest of tests/test_bench.py covers the whole.
"""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm import draws
from agentcomm.channel import Channel
from agentcomm.core import Outgoing, Topology
from agentcomm.rows import copy_rows, count_true, weighted_max
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import grid, make_task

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


#: No delay at all: depth 1, where this step's decisions are the arrivals (no ring of slots).
UNDELAYED = [ChannelSettings(loss=0.3), ChannelSettings(bandwidth=0.95, conflict=0.2),
             ChannelSettings(stale_steps=2, loss=0.2)]


@pytest.mark.parametrize("mixed", [False, True, "undelayed"])
def test_noted_arrivals_equal_the_window_scan(mixed):
    settings = {False: [CASES[0]] * 3, True: CASES, "undelayed": UNDELAYED}[mixed]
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


def _mix_expression(z):
    z = z + draws._GOLDEN
    z = (z ^ (z >> draws._S30)) * draws._M1
    z = (z ^ (z >> draws._S27)) * draws._M2
    return z ^ (z >> draws._S31)


@pytest.mark.parametrize("n", [1, 50, 5000])
def test_in_place_hash_and_top16_equal_the_expression(n):
    rng = np.random.default_rng(4)
    seed = rng.integers(0, 2**63, (n, 1), dtype=np.uint64)
    elements = np.arange(400, dtype=np.uint64)[None, :]
    with np.errstate(over="ignore"):
        want = _mix_expression(_mix_expression(_mix_expression(seed ^ np.uint64(11))
                                               ^ np.uint64(3)) ^ elements)
    np.testing.assert_array_equal(draws.hash64(seed, 11, 3, elements), want)
    np.testing.assert_array_equal(draws.top16(seed, 11, 3, elements),
                                  (want >> np.uint64(48)).astype(np.uint16))
    assert draws.top16(7, 11, 3) == (draws.hash64(7, 11, 3) >> np.uint64(48))


def test_random_walks_of_a_batch_equal_the_per_step_draws():
    seeds, agents = np.array([5, 9, 3, 5]), np.arange(4)
    walks = grid.random_walks(seeds, agents, 12)
    for t in range(12):
        np.testing.assert_array_equal(walks[t], grid.random_walk(seeds, agents, t))
    task = make_task("nav")  # the cache follows the seeds it is asked for
    obs = np.zeros((4, 4, 2), np.int64)
    received = np.zeros((4, 4, task.dim), np.float32)
    for s in (seeds, seeds[::-1].copy(), seeds):
        np.testing.assert_array_equal(task.act(obs, received, s, agents, 3)[..., 0],
                                      grid.random_walk(s, agents, 3))


def _decode_reference(received, seeds, agents, step):
    """The directive decode as it was written before issue 14's speed work."""
    d = received.shape[-1]
    flat = received.reshape(-1, d)
    target = flat.argmax(axis=-1).reshape(received.shape[:-1])
    peak = flat.max(axis=-1).reshape(received.shape[:-1])
    maybe = (flat.sum(axis=-1).reshape(peak.shape) > peak) & (peak >= 0.5)
    ei, ai = np.nonzero(maybe)
    rows = flat[np.flatnonzero(maybe)]
    r, c = np.divmod(np.flatnonzero(rows == peak[ei, ai][:, None]), d)
    count = np.bincount(r, minlength=len(ei))
    k = draws.integers(count, np.asarray(seeds, np.uint64)[ei], grid.P_TIE,
                       np.asarray(agents, np.uint64)[ai], step)
    target[ei, ai] = c[np.cumsum(count) - count + k]
    return np.where(peak >= 0.5, target, -1)


def test_directive_decode_equals_the_reference_on_tie_rows():
    rng = np.random.default_rng(5)
    received = (rng.random((60, 4, 400)) < 0.3).astype(np.float32)
    received[::3] *= np.float32(0.4)  # no directive: below the threshold
    received[1::7] = 0.0
    seeds, agents = np.arange(60) % 7, np.arange(4)
    got = grid.decode_directive(received, seeds, agents, 9)
    np.testing.assert_array_equal(got, _decode_reference(received, seeds, agents, 9))
    assert (got >= 0).sum() > 100


def test_kept_sensing_draws_equal_fresh_ones(monkeypatch):
    from agentcomm.tasks import perception

    seeds = np.array([3, 11, 40])
    fresh = perception._sensing_draws(seeds, 4, 5, 16)
    kept = perception._sensing(seeds, 4, 5, 16)
    np.testing.assert_array_equal(kept, fresh)
    assert not kept.flags.writeable  # shared by later batches: nobody may write it
    assert perception._sensing(seeds, 4, 5, 16) is kept
    monkeypatch.setattr(perception, "SENSE_CACHE_ELEMENTS", 10)  # too large to keep
    big = perception._sensing(seeds, 4, 5, 16)
    assert big is not kept and big.flags.writeable
    np.testing.assert_array_equal(big, fresh)


@pytest.mark.parametrize("shape", [(7, 400), (3, 5, 16), (4, 13), (6, 0), (2, 24)])
def test_count_true_equals_count_nonzero(shape):
    rng = np.random.default_rng(6)
    mask = rng.random(shape) < 0.3
    for m in (mask, mask[..., ::2], mask[::2]):  # contiguous or not, any width
        got = count_true(m)
        np.testing.assert_array_equal(got, np.count_nonzero(m, axis=-1))
        assert got.dtype == np.int64


def test_kept_detections_equal_fresh_ones(monkeypatch):
    from agentcomm.tasks import perception

    task = perception.Perception(n_steps=6)
    seeds = np.array([4, 8, 4, 15])
    kept = task.reset(seeds)["detections"]
    assert not kept.flags.writeable
    monkeypatch.setattr(perception, "SENSE_CACHE_ELEMENTS", 10)  # now made afresh
    fresh = task.reset(seeds)["detections"]
    assert fresh.flags.writeable
    np.testing.assert_array_equal(kept, fresh)
    assert fresh.sum() > 0


def test_keeping_freed_memory_is_idempotent_and_changes_no_result():
    from agentcomm.bench.memory import keep_freed_memory
    from agentcomm.bench.runner import run_batch
    from agentcomm.methods import make_method

    task, method = make_task("cp"), make_method("full")
    settings, seeds = [ChannelSettings(loss=0.2)] * 6, np.arange(6)
    before = run_batch(task, method, settings, seeds).scores["performance"]
    first = keep_freed_memory()
    assert keep_freed_memory() == first  # once per process; False off glibc
    np.testing.assert_array_equal(run_batch(task, method, settings, seeds)
                                  .scores["performance"], before)
