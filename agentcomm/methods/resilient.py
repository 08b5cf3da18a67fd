"""ResilientComm (SPEC.md §5): redundant copies, a newest-message buffer per sender, and
age-weighted fusion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agentcomm.core import EncodeContext, Inbox, Method, Outgoing
from agentcomm.methods.base import F32_BITS
from agentcomm.rows import copy_rows, weighted_max
from agentcomm.wire import age as serial_age
from agentcomm.wire import serial_newer


@dataclass
class Buffer:
    """Newest message per (receiver, incoming link) and its header timestamp."""

    has: np.ndarray      # (E, R, K) bool
    stamp: np.ndarray    # (E, R, K) int
    content: np.ndarray  # (E, R, K, D) float32


class ResilientComm(Method):
    """``redundancy`` copies of every message; receive side keeps a buffer and fuses with
    ``w_j = softmax(-lambda * tau_j)``, scaled so the freshest sender counts fully.

    In bit-budget mode the sender shapes its copies to fit: each copy carries the first
    ``floor(budget / (redundancy * 32))`` elements (two 200-element copies at 1x, as published).
    ``max_age`` forgets buffer entries older than that many steps (None: never).
    """

    name = "resilient"

    def __init__(self, redundancy: int = 2, lam: float = 0.3, max_age: int | None = None,
                 **kwargs) -> None:
        lam = kwargs.pop("lambda", lam)
        if kwargs:
            raise ValueError(f"unknown ResilientComm parameter(s) {sorted(kwargs)}; "
                             "known: redundancy, lambda, max_age")
        if not isinstance(redundancy, int) or not 1 <= redundancy <= 16:
            raise ValueError(f"redundancy {redundancy!r} is out of range: valid range is 1 to 16")
        if lam < 0:
            raise ValueError(f"lambda {lam} must be >= 0")
        if max_age is not None and max_age < 0:
            raise ValueError(f"max_age {max_age} must be >= 0 or None")
        self.redundancy, self.lam, self.max_age = redundancy, float(lam), max_age
        self.copies = redundancy

    def params(self):
        return {"redundancy": self.redundancy, "lambda": self.lam, "max_age": self.max_age}

    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        e, m, d = vectors.shape
        k = self.redundancy
        fit = np.floor(ctx.budget_bits / (k * F32_BITS))
        n = np.where(np.isfinite(ctx.budget_bits), np.minimum(d, fit), d).astype(np.int64)
        return Outgoing(content=vectors, sent=np.ones((e, m, k), dtype=bool),
                        n=np.broadcast_to(n[:, None, None], (e, m, k)).copy(),
                        bits=np.full((e, m, k), F32_BITS, dtype=np.int64))

    def init_state(self, n_episodes: int, n_receivers: int, n_slots: int, dim: int) -> Buffer:
        shape = (n_episodes, n_receivers, n_slots)
        return Buffer(np.zeros(shape, bool), np.zeros(shape, np.int64),
                      np.zeros(shape + (dim,), np.float32))

    def decode(self, state: Buffer, inbox: Inbox, step: int) -> np.ndarray:
        # A copy replaces the entry only if its timestamp is newer (RFC 1982 on 16 bits).
        newer = inbox.present & (~state.has | serial_newer(inbox.stamp, state.stamp))
        if newer.any():
            copy_rows(state.content, inbox.content, newer)
        state.stamp = np.where(newer, inbox.stamp, state.stamp)
        state.has = state.has | newer
        tau = serial_age(step % 65536, state.stamp).astype(np.float64)
        if self.max_age is not None:
            forget = state.has & (tau > self.max_age)
            if forget.any():
                state.content[forget] = 0.0
                state.has = state.has & ~forget
        live = state.has
        if state.content.shape[2] == 1:
            # One sender: its weight is 1 whenever it has an entry (entries without one are 0).
            return state.content[:, :, 0].copy()  # never hand out a view of the buffer
        # softmax(-lambda tau) / max softmax == exp(-lambda (tau - min tau)) over live entries.
        tau_min = np.where(live, tau, np.inf).min(axis=-1, keepdims=True)
        rel = np.where(live, np.exp(-self.lam * (tau - np.where(np.isinf(tau_min), 0, tau_min))),
                       0.0).astype(np.float32)
        return weighted_max(rel, state.content)
