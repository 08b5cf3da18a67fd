"""Bit errors on the serialized message (``--ber``), apart from D6's semantic corruption.

Every bit of a copy's wire message (docs/wire.md: 22-byte header, msgpack framing, then the
payload bytes last) is flipped independently with probability ``ber``.  What the receiver sees
follows from where the flips land, as on a link without an integrity check:

* a flip in the header or the msgpack framing, or in a Q4 padding nibble, makes the message
  undecodable or misrouted: it is rejected (drop reason ``corrupt``);
* flips only in the payload give corrupted values: the payload bytes are flipped and decoded
  with the wire codec itself (:func:`agentcomm.wire.decode_payload`), so a flipped float32
  exponent bit gives the huge or tiny value (or inf/NaN) a real receiver would get.

Flip positions come from geometric gaps between flips (exact for any ber), one uniform per gap
keyed by the copy's identity (seed, link, send step, copy, gap index), so the rejection decided
at transmission and the values corrupted at delivery are the same flips, in process and in the
proxy.  Bits are numbered in transmission order, most significant bit of each byte first.
"""

from __future__ import annotations

import numpy as np

from agentcomm.draws import purpose, uniform
from agentcomm.wire import Encoding, decode_payload, encode_payload, wire_sizes

P_BIT_ERROR = purpose("bit-error")
_ENCODING = {32: Encoding.F32, 4: Encoding.Q4, 0: Encoding.NONE}


def payload_bytes(n, bits) -> np.ndarray:
    n, bits = np.asarray(n, dtype=np.int64), np.asarray(bits, dtype=np.int64)
    return np.where(bits == 32, 4 * n, np.where(bits == 4, (n + 1) // 2, 0))


def flip_positions(seed, link, step, copy, n_bits, ber) -> np.ndarray:
    """Flipped bit positions of each copy: (..., K) int64 padded with -1, K the largest count.

    Arguments broadcast to a leading shape; ``n_bits`` is the wire message length in bits.
    """
    lead = np.broadcast(np.asarray(seed), np.asarray(link), np.asarray(step), np.asarray(copy),
                        np.asarray(n_bits), np.asarray(ber)).shape
    n_bits = np.broadcast_to(np.asarray(n_bits, dtype=np.int64), lead)
    ber = np.broadcast_to(np.asarray(ber, dtype=np.float64), lead)
    log_keep = np.log1p(-np.minimum(ber, 1.0 - 1e-12))
    pos = np.full(lead, -1, dtype=np.int64)
    active = (ber > 0) & (n_bits > 0)
    out: list[np.ndarray] = []
    j = 0
    while active.any():
        u = uniform(seed, P_BIT_ERROR, link, step, copy, np.uint64(j))
        gap = np.floor(np.log1p(-u) / np.where(active, log_keep, -1.0))
        nxt = pos + 1 + np.minimum(gap, np.iinfo(np.int32).max).astype(np.int64)
        active = active & (nxt < n_bits)
        if not active.any():
            break
        pos = np.where(active, nxt, pos)
        out.append(np.where(active, pos, -1))
        j += 1
    if not out:
        return np.full(lead + (0,), -1, dtype=np.int64)
    return np.stack(out, axis=-1)


def rejected(positions: np.ndarray, n, bits) -> np.ndarray:
    """True where a flip hits the header, the msgpack framing or a Q4 padding nibble."""
    n, bits = np.asarray(n, dtype=np.int64), np.asarray(bits, dtype=np.int64)
    wire = wire_sizes(n, bits)
    head_bits = 8 * (wire - payload_bytes(n, bits))
    hit = positions >= 0
    in_head = hit & (positions < head_bits[..., None])
    pad = (bits == 4) & (n % 2 == 1)
    in_pad = hit & pad[..., None] & (positions >= 8 * wire[..., None] - 4)
    return (in_head | in_pad).any(axis=-1)


def corrupt_values(values: np.ndarray, positions: np.ndarray, bits: int) -> np.ndarray:
    """The values a receiver decodes from a payload whose bits at ``positions`` (message
    offsets, all inside the payload, -1 ignored) were flipped."""
    n = values.size
    enc = _ENCODING[int(bits)]
    raw = bytearray(encode_payload(values, enc))
    head_bits = 8 * (int(wire_sizes(n, bits)) - len(raw))
    for p in positions[positions >= 0]:
        b = int(p) - head_bits
        raw[b // 8] ^= 0x80 >> (b % 8)
    return decode_payload(bytes(raw), n, enc)


_Q4_LEVELS = np.arange(16, dtype=np.float32) / np.float32(15)  # as agentcomm.wire decodes


def corrupt_rows(rows: np.ndarray, n_kept: np.ndarray, bits: np.ndarray,
                 positions: np.ndarray) -> np.ndarray:
    """Vectorised :func:`corrupt_values` over rows (R, D) with (R,) kept counts and bits and
    (R, K) flip positions: the same values, bit for bit (a test checks it against the codec).

    F32 payloads are little-endian float32, so a flipped byte ``j`` of element ``i`` is byte
    ``j % 4`` of its little-endian word; Q4 packs element ``2j`` in the high nibble of byte ``j``.
    """
    out = rows.astype("<f4", copy=True)
    n_kept = np.asarray(n_kept, dtype=np.int64)
    bits = np.asarray(bits, dtype=np.int64)
    head = 8 * (wire_sizes(n_kept, bits) - payload_bytes(n_kept, bits))
    r, k = np.nonzero(positions >= 0)
    b = positions[r, k] - head[r]
    inside = b >= 0
    r, b = r[inside], b[inside]
    byte, bit = b // 8, b % 8
    f32 = bits[r] == 32
    if f32.any():
        words = out.view("<u4")
        masks = (np.uint32(0x80) >> bit[f32].astype(np.uint32)) << (
            8 * (byte[f32] % 4)).astype(np.uint32)
        np.bitwise_xor.at(words, (r[f32], byte[f32] // 4), masks.astype(np.uint32))
    q4 = bits[r] == 4
    if q4.any():
        rq = np.unique(r[q4])
        codes = np.rint(np.clip(out[rq], 0, 1) * 15).astype(np.uint8)
        where = np.searchsorted(rq, r[q4])
        high = bit[q4] < 4
        elem = 2 * byte[q4] + (~high)
        mask = (np.uint8(0x8) >> np.where(high, bit[q4], bit[q4] - 4).astype(np.uint8))
        np.bitwise_xor.at(codes, (where, elem), mask.astype(np.uint8))
        kept_q = np.arange(out.shape[1])[None, :] < n_kept[rq][:, None]
        out[rq] = np.where(kept_q, _Q4_LEVELS[codes & 0x0F], out[rq])
    return out.astype(np.float32)
