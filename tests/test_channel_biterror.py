"""Bit errors on the serialized message (channel/biterror.py), checked against the real codec."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.channel import Channel, biterror, rules
from agentcomm.core import Outgoing, Topology
from agentcomm.methods import make_method
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.tasks import make_task
from agentcomm.wire import Encoding, WireError, decode_data, encode_data, wire_size

COORD = Topology.coordinator_to_agents(4)


def test_flip_counts_are_binomial_and_positions_uniform():
    n, n_bits, ber = 4000, 8 * 1638, 2e-4
    pos = biterror.flip_positions(np.uint64(42), np.arange(n, dtype=np.uint64), np.uint64(3),
                                  np.uint64(0), n_bits, ber)
    counts = (pos >= 0).sum(axis=1)
    mean = n_bits * ber
    assert abs(counts.mean() - mean) < 5 * math.sqrt(mean * (1 - ber) / n)
    assert abs(counts.var() - mean) < 0.15 * mean           # binomial: var ~ mean
    flat = pos[pos >= 0]
    hist = np.bincount(flat * 10 // n_bits, minlength=10)
    exp = flat.size / 10
    assert ((hist - exp) ** 2 / exp).sum() < 33.72             # chi-square, 9 dof, 1e-4
    # positions are strictly increasing inside a message (no bit flipped twice)
    for row in pos[:200]:
        r = row[row >= 0]
        assert (np.diff(r) > 0).all()
    assert not biterror.flip_positions(1, 2, 3, 0, n_bits, 0.0).size


@pytest.mark.parametrize("encoding,n", [(Encoding.F32, 400), (Encoding.F32, 7),
                                        (Encoding.Q4, 400), (Encoding.Q4, 201)])
def test_rejection_and_values_equal_what_the_real_decoder_sees(encoding, n):
    """A copy is rejected exactly when its flipped bytes fail to decode or decode to another
    header; otherwise the decoded values are corrupt_values'."""
    bits = 32 if encoding is Encoding.F32 else 4
    rng = np.random.default_rng(0)  # the test's own content; the flips are the channel's
    values = (rng.integers(0, 16, n) / 15).astype(np.float32)
    msg = encode_data(sender=0xFFFE, receiver=1, stamp=5, seq=9, copy=0, episode=3,
                      values=values, encoding=encoding)
    assert len(msg) == wire_size(n, encoding)
    ber = 3.0 / (8 * len(msg))                                # about 3 flips a message
    n_rej = n_ok = 0
    for k in range(400):
        pos = biterror.flip_positions(np.uint64(42), np.uint64(k), np.uint64(0), np.uint64(0),
                                      8 * len(msg), ber)
        raw = bytearray(msg)
        for p in pos[pos >= 0]:
            raw[p // 8] ^= 0x80 >> (p % 8)
        try:
            got = decode_data(bytes(raw))
            same_header = got.header == decode_data(msg).header
        except WireError:
            got, same_header = None, False
        rej = bool(biterror.rejected(pos, n, bits))
        assert rej == (not same_header), (k, pos)
        if not rej:
            want = biterror.corrupt_values(values, pos, bits)
            np.testing.assert_array_equal(got.values.view(np.uint32), want.view(np.uint32))
            n_ok += 1
        else:
            n_rej += 1
    assert n_rej > 20 and n_ok > 20


def run(settings, e=60, steps=40, bits=32, copies=1):
    ch = Channel([settings] * e, 42 + np.arange(e), COORD, steps, copies, 400)
    m = COORD.n_messages
    content = np.zeros((e, m, 400), np.float32)
    content[..., 17] = 1.0
    out = Outgoing(content, np.ones((e, m, copies), bool), np.full((e, m, copies), 400, np.int64),
                   np.full((e, m, copies), bits, np.int64))
    res = []
    for t in range(steps):
        tx = ch.transmit(t, out)
        res.append((tx, ch.deliver(t)))
    return res, content


@pytest.mark.parametrize("bits", [32, 4])
def test_through_the_channel(bits):
    ber = 1e-4
    res, content = run(ChannelSettings(ber=ber), bits=bits)
    n = sum(tx.reason.size for tx, _ in res)
    rej = sum(int((tx.reason == rules.DROP_CORRUPT).sum()) for tx, _ in res)
    enc = Encoding.F32 if bits == 32 else Encoding.Q4
    head = 8 * (wire_size(400, enc) - biterror.payload_bytes(400, bits))
    p = 1 - (1 - ber) ** int(head)
    assert abs(rej - n * p) <= 4.5 * math.sqrt(n * p * (1 - p))
    handed = [(dl.content, dl.present) for _, dl in res]
    changed = sum(int(((c != content).any(-1) & pr).sum()) for c, pr in handed)
    delivered = sum(int(pr.sum()) for _, pr in handed)
    q = 1 - (1 - ber) ** (8 * int(biterror.payload_bytes(400, bits)))
    # a payload flip always changes the decoded values (F32 bits, Q4 levels are a bijection)
    assert abs(changed - delivered * q) <= 4.5 * math.sqrt(delivered * q * (1 - q))
    again, _ = run(ChannelSettings(ber=ber), bits=bits)
    for (a_tx, a_dl), (b_tx, b_dl) in zip(res, again, strict=True):
        np.testing.assert_array_equal(a_tx.reason, b_tx.reason)
        np.testing.assert_array_equal(a_dl.content.view(np.uint32), b_dl.content.view(np.uint32))


def test_stale_repeat_repeats_the_corrupted_values():
    res, _ = run(ChannelSettings(ber=3e-4, stale_steps=4))
    for (_, prev), (_, cur) in zip(res, res[1:], strict=False):
        same = cur.stale & prev.present & (cur.send_step == prev.send_step)
        np.testing.assert_array_equal(cur.content[same].view(np.uint32),
                                      prev.content[same].view(np.uint32))


@pytest.mark.parametrize("task,method", [("nav", "full"), ("cp", "resilient"),
                                         ("search", "compressed")])
def test_tasks_and_methods_run_on_corrupted_floats(task, method):
    """Flipped exponent bits give inf, NaN or huge values; every method and task must take
    them without failing (they are what a receiver would decode)."""
    res = run_batch(make_task(task), make_method(method), [ChannelSettings(ber=1e-3)] * 6,
                    42 + np.arange(6))
    assert np.isfinite(res.scores["performance"]).all()


def test_ber_validation():
    with pytest.raises(SettingsError, match="--ber .* out of range"):
        ChannelSettings(ber=0.5)
    assert "ber" not in ChannelSettings().to_dict()


@pytest.mark.parametrize("bits", [32, 4])
def test_vectorised_corruption_equals_the_codec_path(bits):
    rng = np.random.default_rng(1)
    r, d = 300, 400
    rows = (rng.integers(0, 16, (r, d)) / 15).astype(np.float32)
    kept = rng.integers(1, d + 1, r)
    b = np.full(r, bits)
    pos = biterror.flip_positions(np.uint64(5), np.arange(r, dtype=np.uint64), np.uint64(1),
                                  np.uint64(0), 8 * biterror.wire_sizes(kept, b), 2e-3)
    ok = ~biterror.rejected(pos, kept, b)
    got = biterror.corrupt_rows(rows[ok], kept[ok], b[ok], pos[ok])
    for i, row in enumerate(np.flatnonzero(ok)):
        want = biterror.corrupt_values(rows[row, : kept[row]], pos[row], bits)
        np.testing.assert_array_equal(got[i, : kept[row]].view(np.uint32), want.view(np.uint32))
        np.testing.assert_array_equal(got[i, kept[row]:], rows[row, kept[row]:])
    assert ok.sum() > 50
