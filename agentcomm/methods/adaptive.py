"""AdaptiveComm: chooses fidelity, compression and redundancy per message, and adapts its
fusion to the channel it observes.

What each side can know, and why the two sides adapt to different things: a sender has no
return channel (the coordinator of NAV and SEARCH receives nothing, and ``check_method``
requires ``encode`` to be a pure function of the step's vectors and context), so it cannot
learn the loss rate.  It adapts to what it *does* observe: its own vectors and its bit budget.

* **fidelity vs compression**: a message that the 4-bit grid represents exactly (binary
  detection grids, one-hot directives) is sent at 4 bits per element, for free; one that it
  would distort is sent at 32 bits (fidelity) unless the budget cannot carry a full copy at 32
  bits, then at 4 bits (compression beats truncation: all elements survive, each rounded);
* **redundancy**: as many full copies as fit in ``min(budget, spend_bits)`` bits per link and
  step (``spend_bits`` defaults to one full-precision payload, Full-Comm's own load), at most
  ``max_copies``; each copy meets the loss draw independently, so k copies lose a step with
  probability p^k instead of p; when not even one full copy fits, one copy of the largest
  prefix that does.

A receiver adapts to online estimates from its own inbox, per incoming link:

* **delivery gap**: the header timestamps of fresh copies give the steps between deliveries
  (sequence gaps), an EWMA of which is the expected age spread that loss alone causes;
* **content churn**: the fraction of a sender's positive elements that change between
  consecutive fresh copies (EWMA): how fast what it says goes stale.

It keeps ResilientComm's newest-message buffer, and fuses senders with
``w_j = exp(-lambda_j (tau_j - tau_min) / gap_j)``, ``lambda_j = lambda * min(1, churn_j /
churn_ref)``: age differences that loss alone explains are not held against a sender, and age
costs nothing when a sender's content does not change (a static scene), while content that
churns is weighed as ResilientComm would (docs/beyond.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agentcomm.core import EncodeContext, Inbox, Method, Outgoing
from agentcomm.methods.base import F32_BITS, Q4_BITS
from agentcomm.rows import copy_rows, weighted_max
from agentcomm.settings import FULL_PAYLOAD_BITS
from agentcomm.wire import age as serial_age
from agentcomm.wire import quantize4, serial_newer

#: Weight of a new observation in the receiver's EWMA estimates.
EWMA = 0.2


@dataclass
class AdaptiveState:
    """Per (episode, receiver, incoming link): the newest message and the link's estimates."""

    has: np.ndarray      # (E, R, K) bool
    stamp: np.ndarray    # (E, R, K) int
    content: np.ndarray  # (E, R, K, D) float32
    gap: np.ndarray      # (E, R, K) float: EWMA of steps between fresh deliveries (>= 1)
    churn: np.ndarray    # (E, R, K) float: EWMA of the changed fraction of positive elements


class AdaptiveComm(Method):
    """See the module docstring; parameters: ``max_copies`` (8), ``spend_bits`` (12 800 bits
    per link and step), ``lambda`` (0.3, the age weight for fully churning content),
    ``churn_ref`` (0.25)."""

    name = "adaptive"

    def __init__(self, max_copies: int = 8, spend_bits: float = FULL_PAYLOAD_BITS,
                 lam: float = 0.3, churn_ref: float = 0.25, **kwargs) -> None:
        lam = kwargs.pop("lambda", lam)
        if kwargs:
            raise ValueError(f"unknown AdaptiveComm parameter(s) {sorted(kwargs)}; known: "
                             "max_copies, spend_bits, lambda, churn_ref")
        if not isinstance(max_copies, int) or not 1 <= max_copies <= 16:
            raise ValueError(f"max_copies {max_copies!r} is out of range: valid range is 1 to 16")
        if not spend_bits >= Q4_BITS:
            raise ValueError(f"spend_bits {spend_bits} must be at least {Q4_BITS}")
        if lam < 0:
            raise ValueError(f"lambda {lam} must be >= 0")
        if not churn_ref > 0:
            raise ValueError(f"churn_ref {churn_ref} must be > 0")
        self.max_copies, self.spend_bits = max_copies, float(spend_bits)
        self.lam, self.churn_ref = float(lam), float(churn_ref)
        self.copies = max_copies

    def params(self):
        return {"max_copies": self.max_copies, "spend_bits": self.spend_bits,
                "lambda": self.lam, "churn_ref": self.churn_ref}

    # --- sender --------------------------------------------------------------------------------
    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        e, m, d = vectors.shape
        q = quantize4(vectors)
        exact = (q == vectors).all(axis=-1)                               # (E, M)
        spend = np.minimum(np.asarray(ctx.budget_bits, dtype=np.float64), self.spend_bits)
        spend = np.broadcast_to(spend[:, None], (e, m))
        # 32 bits only when the message needs them and one full copy of them fits.
        bits = np.where(exact | (spend < d * F32_BITS), Q4_BITS, F32_BITS)
        full = np.floor(spend / (d * bits)).astype(np.int64)             # full copies that fit
        k = np.clip(full, 1, self.max_copies)
        n = np.where(full >= 1, d, np.floor(spend / bits)).astype(np.int64)
        content = np.where((bits == Q4_BITS)[..., None], q, vectors).astype(np.float32)
        c = np.arange(self.max_copies)
        sent = c[None, None, :] < k[..., None]
        shape = (e, m, self.max_copies)
        return Outgoing(content=content, sent=sent,
                        n=np.broadcast_to(n[..., None], shape).copy(),
                        bits=np.broadcast_to(bits[..., None], shape).astype(np.int64))

    # --- receiver ------------------------------------------------------------------------------
    def init_state(self, n_episodes: int, n_receivers: int, n_slots: int,
                   dim: int) -> AdaptiveState:
        shape = (n_episodes, n_receivers, n_slots)
        return AdaptiveState(np.zeros(shape, bool), np.zeros(shape, np.int64),
                             np.zeros(shape + (dim,), np.float32), np.ones(shape),
                             np.zeros(shape))

    def decode(self, state: AdaptiveState, inbox: Inbox, step: int) -> np.ndarray:
        newer = inbox.present & (~state.has | serial_newer(inbox.stamp, state.stamp))
        seen = newer & state.has
        if seen.any():
            # Estimates from this link's own deliveries: the gap since the last fresh copy and
            # how much of what the sender says changed.
            gap = serial_age(inbox.stamp, state.stamp).astype(np.float64)
            state.gap = np.where(seen, (1 - EWMA) * state.gap + EWMA * gap, state.gap)
            old, new = state.content[seen], inbox.content[seen]
            pos = ((old >= 0.5) | (new >= 0.5)).sum(axis=-1)
            changed = (np.abs(old - new) >= 0.5).sum(axis=-1) / np.maximum(pos, 1)
            churn = state.churn[seen]
            state.churn[seen] = (1 - EWMA) * churn + EWMA * changed
        if newer.any():
            copy_rows(state.content, inbox.content, newer)
        state.stamp = np.where(newer, inbox.stamp, state.stamp)
        state.has = state.has | newer
        if state.content.shape[2] == 1:
            return state.content[:, :, 0].copy()
        live = state.has
        tau = serial_age(step % 65536, state.stamp).astype(np.float64)
        tau_min = np.where(live, tau, np.inf).min(axis=-1, keepdims=True)
        rel = (tau - np.where(np.isinf(tau_min), 0, tau_min)) / np.maximum(state.gap, 1.0)
        lam = self.lam * np.minimum(1.0, state.churn / self.churn_ref)
        w = np.where(live, np.exp(-lam * rel), 0.0).astype(np.float32)
        return weighted_max(w, state.content)
