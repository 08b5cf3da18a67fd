"""Counter-based random draws: every draw is a pure function of its keys.

SPEC.md §2 requires that every random draw be a pure function of (episode seed, purpose, link,
step, copy).  A stateful generator cannot give that: its output depends on how many draws were
made before, i.e. on message arrival order and process scheduling.  We therefore hash the keys
with SplitMix64 finalisers (Steele et al., 2014), vectorised with numpy broadcasting, so one call
serves a single message in the proxy and a (episodes x links x steps x copies) block in the
in-process benchmark, bit for bit the same.

Cost matters (the whole published sweep must run in seconds): mix the small-shaped keys first and
the large-shaped key (usually the element index) last, so broadcasting does the wide work once.
"""

from __future__ import annotations

import zlib

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO53 = 1.0 / float(1 << 53)


def purpose(name: str) -> int:
    """Stable 32-bit id of a draw's purpose ("loss", "delay", ...), the same on every host."""
    return zlib.crc32(name.encode("utf-8"))


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser; wraps modulo 2**64 (numpy integer arrays wrap silently)."""
    z = z + _GOLDEN
    if not (isinstance(z, np.ndarray) and z.size >= 4096):  # small: fewer calls win
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        return z ^ (z >> _S31)
    return _mix_rest(z, np.empty_like(z))


def _mix_rest(z: np.ndarray, tmp: np.ndarray, last: bool = True) -> np.ndarray:
    """The finaliser after its first addition, in place on ``z`` (a fresh array) with one
    scratch array: the same values as the expression form, without a temporary per operation
    (a block of draws is memory-bound).  ``last=False`` leaves out the final xor-shift, which
    changes none of the top 33 bits (for callers that keep only those)."""
    np.right_shift(z, _S30, out=tmp)
    z ^= tmp
    z *= _M1
    np.right_shift(z, _S27, out=tmp)
    z ^= tmp
    z *= _M2
    if last:
        np.right_shift(z, _S31, out=tmp)
        z ^= tmp
    return z


def hash64(seed, purpose_id: int, *keys) -> np.ndarray:
    """64-bit hash of (seed, purpose, *keys); arguments broadcast like numpy operands.

    Keys must be non-negative integers (scalars or arrays).  Order them small shape first.
    """
    with np.errstate(over="ignore"):
        h = _mix(np.asarray(seed, dtype=np.uint64) ^ np.uint64(purpose_id))
        for k in keys:
            h = _mix(h ^ np.asarray(k, dtype=np.uint64))
    return h


def top16(seed, purpose_id: int, *keys) -> np.ndarray:
    """``hash64(seed, purpose_id, *keys) >> 48`` as uint16, cheaper: the last key (the wide
    one) is mixed in place and without the final xor-shift, whose shift by 31 reaches none of
    the top 16 bits.  Bit for bit the same draws."""
    with np.errstate(over="ignore"):
        z = hash64(seed, purpose_id, *keys[:-1]) ^ np.asarray(keys[-1], dtype=np.uint64)
        if not (isinstance(z, np.ndarray) and z.size >= 4096):  # small: the plain form
            return (_mix(z) >> np.uint64(48)).astype(np.uint16)
        z += _GOLDEN
        z = _mix_rest(z, np.empty_like(z), last=False)
    z >>= np.uint64(48)
    return z.astype(np.uint16)


def uniform(seed, purpose_id: int, *keys) -> np.ndarray:
    """Uniform float64 in [0, 1) from 53 hash bits."""
    return (hash64(seed, purpose_id, *keys) >> _S11).astype(np.float64) * _TWO53


def integers(n, seed, purpose_id: int, *keys) -> np.ndarray:
    """Uniform integers in {0, ..., n-1}; ``n`` may be an array that broadcasts."""
    u = uniform(seed, purpose_id, *keys)
    return np.minimum((u * np.asarray(n)).astype(np.int64), np.asarray(n, dtype=np.int64) - 1)


def permutation(n: int, seed, purpose_id: int, *keys) -> np.ndarray:
    """A random permutation of range(n) per leading index: argsort of n hashed keys.

    ``seed`` and ``keys`` broadcast to a leading shape S; the result has shape S + (n,).
    """
    lead = np.broadcast(np.asarray(seed), *[np.asarray(k) for k in keys]).shape
    expand = [np.asarray(k)[..., None] for k in keys]
    h = hash64(np.asarray(seed)[..., None], purpose_id, *expand, np.arange(n, dtype=np.uint64))
    h = np.broadcast_to(h, lead + (n,))
    return np.argsort(h, axis=-1, kind="stable")


def per_seed(fn, seeds: np.ndarray) -> np.ndarray:
    """``fn(unique_seeds)`` broadcast back to ``seeds``: draws that depend on the seed alone are
    made once per distinct seed (a sweep repeats the same seeds at every severity)."""
    seeds = np.asarray(seeds)
    uniq, inv = np.unique(seeds, return_inverse=True)
    return fn(uniq)[inv.reshape(-1)]
