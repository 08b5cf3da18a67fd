"""The impairment rules of SPEC.md §3 as pure, vectorised functions of seeded draws.

No state and no I/O: :class:`agentcomm.channel.Channel` composes these per step, in process and
inside the networked proxy alike.  Every function broadcasts over its array arguments, so the
same call decides one copy or (episodes x links x steps x copies) of them.

Keys of the draws: ``seed`` is the episode seed; ``link`` is :func:`link_key` of the
(sender, receiver) pair; ``step`` is the send step of the copy; ``copy`` is the copy index.
"""

from __future__ import annotations

import numpy as np

from agentcomm.draws import integers, purpose, top16, uniform

P_LOSS = purpose("loss")
P_GILBERT = purpose("gilbert-elliott")
P_ASYNC = purpose("async-delay")
P_STALE = purpose("stale-phase")
P_CONFLICT = purpose("conflict")
P_CONFLICT_CELL = purpose("conflict-cell")

#: Loss probabilities of the Gilbert-Elliott states (SPEC.md §3).
GE_GOOD_LOSS = 0.02
GE_BAD_LOSS = 0.95

# Why a reason code per copy: the recorder, `agentcomm info` and the failure tags all need to
# say *why* a copy never arrived, not only that it did not.
NOT_SENT = -1
IN_FLIGHT = 0
DROP_LOSS = 1
DROP_BANDWIDTH = 2
DROP_BUDGET = 3
DROP_CORRUPT = 4   # bit errors hit the header or framing (channel/biterror.py)
DROP_QUEUE = 5     # the link's queue was full (channel/queue.py)
DROP_COLLISION = 7  # lost the shared medium to another copy (channel/contention.py)
REASONS = {NOT_SENT: "not-sent", IN_FLIGHT: "in-flight", DROP_LOSS: "loss",
           DROP_BANDWIDTH: "bandwidth", DROP_BUDGET: "budget", DROP_CORRUPT: "corrupt",
           DROP_QUEUE: "queue", DROP_COLLISION: "collision"}


def link_key(sender, receiver) -> np.ndarray:
    """One integer per link for the draws: ``sender * 2**16 + receiver`` (node ids are u16)."""
    return np.asarray(sender, dtype=np.uint64) * np.uint64(65536) + np.asarray(
        receiver, dtype=np.uint64)


# --- D2: loss ---------------------------------------------------------------------------------

def gilbert_params(mean_loss, burst):
    """(pi_B, P(G->B), P(B->G), p_good, p_bad) for a target mean loss and burstiness b.

    SPEC: ``pi_B = (p - 0.02) / 0.93`` clamped to [0, 1].  Where the clamp bites (p < 2 % or
    p > 95 %) we move the state's own loss to p instead, so the mean loss is exactly p
    everywhere; in particular 0 % means no loss at all, not the Good state's 2 % (docs/channel.md).
    """
    p = np.asarray(mean_loss, dtype=np.float64)
    b = np.asarray(burst, dtype=np.float64)
    pi_b = np.clip((p - GE_GOOD_LOSS) / (GE_BAD_LOSS - GE_GOOD_LOSS), 0.0, 1.0)
    p_good = np.minimum(GE_GOOD_LOSS, p)
    p_bad = np.maximum(GE_BAD_LOSS, p)
    return pi_b, pi_b * (1.0 - b), (1.0 - pi_b) * (1.0 - b), p_good, p_bad


def gilbert_bad_states(seed, link, n_steps: int, mean_loss, burst) -> np.ndarray:
    """Bad-state flags (..., T) of each link's chain; it moves once per step.

    ``seed``, ``mean_loss`` and ``burst`` broadcast with ``link`` to a leading shape.  Step 0 is
    drawn from the stationary distribution, so every step has the same marginal loss.
    """
    pi_b, g2b, b2g, _, _ = gilbert_params(mean_loss, burst)
    return two_state_chain(seed, link, n_steps, pi_b, g2b, b2g)


def two_state_chain(seed, link, n_steps: int, pi_b, g2b, b2g) -> np.ndarray:
    """Bad-state flags (..., T) of two-state chains that move once per step: the one chain
    every Gilbert-Elliott reading (SPEC's, the paper's persistence, netem's gemodel) runs.

    Step 0 is drawn from the stationary distribution, so every step has the same marginal.
    ``seed``, ``pi_b``, ``g2b``, ``b2g`` broadcast with ``link`` to the leading shape.
    """
    u = uniform(np.asarray(seed)[..., None], P_GILBERT, np.asarray(link)[..., None],
                np.arange(n_steps, dtype=np.uint64))
    lead = u.shape[:-1]
    bad = np.empty(u.shape, dtype=bool)
    state = u[..., 0] < np.broadcast_to(pi_b, lead)
    bad[..., 0] = state
    g2b = np.broadcast_to(g2b, lead)
    b2g = np.broadcast_to(b2g, lead)
    for t in range(1, n_steps):
        ut = u[..., t]
        state = np.where(state, ut >= b2g, ut < g2b)
        bad[..., t] = state
    return bad


def loss_drops(seed, link, step, copy, p_loss) -> np.ndarray:
    """Bernoulli loss: copy dropped when its draw is below its loss probability.

    Gilbert-Elliott passes ``p_loss = where(bad, p_bad, p_good)``; the draw is the same.
    """
    return uniform(seed, P_LOSS, link, step, copy) < p_loss


# --- D1 + D4: delay ---------------------------------------------------------------------------

def copy_delays(seed, link, step, copy, latency_steps, async_max) -> np.ndarray:
    """Steps from send to delivery: fixed latency plus a uniform {0..async_max} extra delay."""
    extra = integers(np.asarray(async_max, dtype=np.int64) + 1, seed, P_ASYNC, link, step, copy)
    return np.asarray(latency_steps, dtype=np.int64) + np.where(np.asarray(async_max) > 0,
                                                                extra, 0)


# --- D3 and the bit budget: truncation --------------------------------------------------------

def kept_by_capacity(n, bits, capacity_bits) -> np.ndarray:
    """D3: elements kept of a copy of ``n`` elements under a per-copy capacity (bits).

    ``capacity_bits`` may be ``inf`` (no collapse).  Returns ``min(n, floor(C / bits))``; a
    result of 0 for a non-empty copy means it is dropped (capacity below one element).
    """
    n = np.asarray(n, dtype=np.int64)
    bits = np.maximum(np.asarray(bits, dtype=np.int64), 1)
    cap = np.asarray(capacity_bits, dtype=np.float64)
    fit = np.where(np.isinf(cap), n, np.floor(np.where(np.isinf(cap), 0, cap) / bits))
    return np.minimum(n, fit.astype(np.int64))


def kept_by_budget(n, bits, sent, budget_bits) -> np.ndarray:
    """Bit-budget mode: copies (last axis, in copy order) share one per-link per-step budget.

    Every sent copy consumes budget whether or not it is later lost: the budget is what the
    link can carry, spent at transmission (docs/channel.md).  ``budget_bits`` broadcasts over
    the leading axes and may be ``inf``.
    """
    n = np.asarray(n, dtype=np.int64)
    bits = np.maximum(np.asarray(bits, dtype=np.int64), 1)
    sent = np.asarray(sent, dtype=bool)
    left = np.broadcast_to(np.asarray(budget_bits, dtype=np.float64), n.shape[:-1]).copy()
    kept = np.zeros(n.shape, dtype=np.int64)
    for c in range(n.shape[-1]):
        fit = np.where(np.isinf(left), n[..., c],
                       np.floor(np.where(np.isinf(left), 0, left) / bits[..., c]))
        k = np.where(sent[..., c], np.minimum(n[..., c], fit.astype(np.int64)), 0)
        kept[..., c] = k
        left = left - k * bits[..., c]
    return kept


# --- D5: stale memory -------------------------------------------------------------------------

def stale_phase(seed, receiver, period) -> np.ndarray:
    """Per-receiver random phase of the refresh schedule, in {0..period-1}."""
    return integers(np.asarray(period, dtype=np.int64), seed, P_STALE, receiver)


def is_refresh(step, phase, period) -> np.ndarray:
    """A receiver's model of its senders is refreshed at steps with ``(t + phase) % period == 0``.

    ``period = stale_steps + 1``; period 1 refreshes every step (no staleness).
    """
    return (np.asarray(step) + np.asarray(phase)) % np.asarray(period) == 0


# --- D6: conflicting evidence -----------------------------------------------------------------

def conflict_draws(seed, link, step, copy, elements) -> np.ndarray:
    """16-bit uniform draw per element of a copy; element ``i`` conflicts when
    ``draw < conflict_threshold(p)``.  16 bits resolve every SPEC severity (multiples of 4 %)."""
    return top16(seed, P_CONFLICT, link, step, copy, elements)


def conflict_threshold(p) -> np.ndarray:
    return np.round(np.asarray(p, dtype=np.float64) * 65536.0).astype(np.int64)


def apply_conflict(content: np.ndarray, n_kept, draws: np.ndarray, threshold, seed, link, step,
                   copy) -> np.ndarray:
    """D6 on delivered payloads (..., D), returning a new array.

    Each kept element whose draw is below threshold conflicts: a 0 becomes a positive (1.0, the
    top of the [0, 1] message range); a positive becomes 0 and its value reappears at a random
    kept cell (wrong position), drawn from (seed, link, step, copy, element).  Leading axes of
    ``content`` are matched by ``n_kept``, ``threshold``, ``seed``, ``link``, ``step``, ``copy``.
    """
    d = content.shape[-1]
    n_kept = np.asarray(n_kept, dtype=np.int64)
    thr = np.asarray(threshold)[..., None]
    # Compare in 16 bits where the threshold fits (every p < 1): half the memory traffic.
    hit = draws < thr.astype(np.uint16) if (thr < 65536).all() else draws < thr
    if (n_kept < d).any():
        hit &= np.arange(d) < n_kept[..., None]
    # A hit element that is not positive becomes max(x, 1) = 1.0 and hit positives are zeroed
    # below, so ``maximum(content, hit)`` is exact; a ``where`` on a random mask is ~6x slower
    # (branch misprediction).
    out = np.maximum(content, hit, dtype=content.dtype)
    # The hit positives move: one flat nonzero of their mask (far cheaper than an N-d
    # nonzero, and cheaper than listing every positive first once positives are not rare).
    positive = content > 0
    positive &= hit
    flat = np.flatnonzero(positive)
    if flat.size:
        row, col = np.divmod(flat, d)
        lead = np.unravel_index(row, content.shape[:-1])
        bcast = lambda a: np.broadcast_to(np.asarray(a), content.shape[:-1])[lead]  # noqa: E731
        cells = integers(bcast(n_kept), bcast(seed), P_CONFLICT_CELL, bcast(link), bcast(step),
                         bcast(copy), col)
        out.reshape(-1)[flat] = 0.0
        np.maximum.at(out, lead + (cells,), content.reshape(-1)[flat])
    return out
