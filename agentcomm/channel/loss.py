"""D2 loss models as pure, vectorised, seeded rules: which copies a link drops.

Beside SPEC's Bernoulli loss and its Gilbert-Elliott variant (``--burst``, lag-1
autocorrelation reading), this module holds the readings and models network people use
(docs/channel-models.md):

* the paper's *persistence* reading of ``b``: P(stay in Bad) = b, P(Good -> Bad) from
  stationarity at the same 2 %/95 % state losses and the same target mean loss;
* netem's ``loss gemodel P R 1-H 1-K``: a two-state chain with its four parameters;
* netem's ``loss state P13 P31 P32 P23 P14``: the 4-state Markov model of Salsano et al.

Every chain belongs to a link and moves once per step; all copies of one step share its state
(SPEC.md §3, as for Gilbert-Elliott).  Every two-state chain draws from the same purpose, so
the readings differ only by their parameters (common random numbers: comparisons between
readings are sharper than independent draws would make them).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agentcomm.channel import rules
from agentcomm.draws import purpose, uniform
from agentcomm.settings import GE_BAD_LOSS, GE_GOOD_LOSS, ChannelSettings, ge_bad_share

P_4STATE = purpose("loss-4state")

#: The 4-state model's states, numbered as in netem and Salsano et al.: 1 = received in a gap
#: period, 2 = received in a burst, 3 = lost in a burst, 4 = isolated loss in a gap period.
GAP_RX, BURST_RX, BURST_LOST, GAP_LOST = 1, 2, 3, 4


def persistence_params(mean_loss: float, burst: float) -> tuple[float, float, float, float,
                                                                 float]:
    """(pi_B, P(G->B), P(B->G), p_good, p_bad) when ``b`` is the probability of staying Bad.

    ``P(B->G) = 1 - b``; stationarity ``pi_B = g2b / (g2b + b2g)`` gives
    ``g2b = pi_B (1 - b) / (1 - pi_B)``.  The state losses and pi_B are SPEC's (with the same
    edge rule as :func:`rules.gilbert_params`), so the mean loss is the target exactly.  Feasible
    only while ``pi_B <= 1 / (2 - b)`` (settings refuse the rest), or at SPEC's edge
    ``pi_B = 1`` (loss >= 95 %), where the chain stays Bad as in the autocorrelation reading.
    """
    pi_b = ge_bad_share(mean_loss)
    if pi_b >= 1.0:  # SPEC's edge (loss >= 95 %): always Bad, the Bad state losing the target
        return 1.0, 1.0, 0.0, min(GE_GOOD_LOSS, mean_loss), max(GE_BAD_LOSS, mean_loss)
    b2g = 1.0 - burst
    g2b = min(1.0, pi_b * b2g / (1.0 - pi_b))
    return pi_b, g2b, b2g, min(GE_GOOD_LOSS, mean_loss), max(GE_BAD_LOSS, mean_loss)


def gemodel_params(p: float, r: float, bad_loss: float, good_loss: float
                   ) -> tuple[float, float, float, float, float]:
    """(pi_B, P(G->B), P(B->G), p_good, p_bad) of netem's ``gemodel p r 1-h 1-k``.

    A chain that never moves (p = r = 0) starts in Good, as netem's does.
    """
    pi_b = p / (p + r) if p + r > 0 else 0.0
    return pi_b, p, r, good_loss, bad_loss


def two_state_params(s: ChannelSettings) -> tuple[float, float, float, float, float] | None:
    """The two-state chain ``s`` asks for, or None (Bernoulli or 4-state)."""
    if s.gemodel is not None:
        return gemodel_params(*s.gemodel)
    if s.burst is None:
        return None
    if s.burst_reading == "persistence":
        return persistence_params(s.loss, s.burst)
    return tuple(float(x) for x in rules.gilbert_params(s.loss, s.burst))  # type: ignore


def stationary_loss(s: ChannelSettings) -> float:
    """The mean loss per copy the settings' model realises in the long run."""
    two = two_state_params(s)
    if two is not None:
        pi_b, _, _, p_good, p_bad = two
        return pi_b * p_bad + (1.0 - pi_b) * p_good
    if s.loss_state is not None:
        pi = four_state_stationary(*s.loss_state)
        return float(pi[BURST_LOST - 1] + pi[GAP_LOST - 1])
    return s.loss


def mean_bad_run(s: ChannelSettings) -> float:
    """Mean length in steps of a run of the lossy state: Bad for the two-state chains, state 3
    (lost in a burst) for the 4-state model; 1 for Bernoulli; inf if the state never ends."""
    two = two_state_params(s)
    if two is not None:
        b2g = two[2]
        return float("inf") if b2g == 0 else 1.0 / b2g
    if s.loss_state is not None:
        _, p31, p32, _, _ = s.loss_state
        return float("inf") if p31 + p32 == 0 else 1.0 / (p31 + p32)
    return 1.0


def four_state_stationary(p13: float, p31: float, p32: float, p23: float, p14: float
                          ) -> np.ndarray:
    """Stationary distribution (pi1, pi2, pi3, pi4) of the 4-state chain.

    Balance: pi4 = p14 pi1, p23 pi2 = p32 pi3, p31 pi3 = p13 pi1, so with
    D = p31 p23 (1 + p14) + p13 (p23 + p32): pi1 = p31 p23 / D, pi2 = p13 p32 / D,
    pi3 = p13 p23 / D, pi4 = p14 p31 p23 / D.  D = 0 only for chains that never leave their
    start (state 1), which is what they are given.
    """
    d = p31 * p23 * (1.0 + p14) + p13 * (p23 + p32)
    if d == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.array([p31 * p23, p13 * p32, p13 * p23, p14 * p31 * p23]) / d


two_state_chain = rules.two_state_chain  # the one two-state chain (rules.py)


def four_state_chain(seed, link, n_steps: int, probs) -> np.ndarray:
    """States (..., T) in {1, 2, 3, 4} of 4-state chains that move once per step.

    ``probs`` is (..., 5) = (p13, p31, p32, p23, p14) broadcasting with ``seed`` and ``link``.
    One uniform per step picks the move, in netem's order of the outcomes (state 1: to 4 below
    p14, to 3 below p14 + p13, else stay; state 3: to 2 below p32, to 1 below p32 + p31, else
    stay; state 2: to 3 below p23; state 4: always back to 1).  Step 0 is stationary.
    """
    probs = np.asarray(probs, dtype=np.float64)
    u = uniform(np.asarray(seed)[..., None], P_4STATE, np.asarray(link)[..., None],
                np.arange(n_steps, dtype=np.uint64))
    lead = u.shape[:-1]
    p13, p31, p32, p23, p14 = (np.broadcast_to(probs[..., i], lead) for i in range(5))
    pi = np.apply_along_axis(lambda v: four_state_stationary(*v), -1,
                             probs.reshape(-1, 5)).reshape(probs.shape[:-1] + (4,))
    cum = np.broadcast_to(np.cumsum(pi, axis=-1), lead + (4,))
    states = np.empty(u.shape, dtype=np.int8)
    state = (1 + (u[..., 0:1] >= cum[..., :3]).sum(axis=-1)).astype(np.int8)
    states[..., 0] = state
    for t in range(1, n_steps):
        ut = u[..., t]
        from_gap = np.where(ut < p14, GAP_LOST, np.where(ut < p14 + p13, BURST_LOST, GAP_RX))
        from_burst_rx = np.where(ut < p23, BURST_LOST, BURST_RX)
        from_lost = np.where(ut < p32, BURST_RX, np.where(ut < p32 + p31, GAP_RX, BURST_LOST))
        state = np.select([state == GAP_RX, state == BURST_RX, state == BURST_LOST],
                          [from_gap, from_burst_rx, from_lost], GAP_RX).astype(np.int8)
        states[..., t] = state
    return states


def copy_loss_probability(settings: Sequence[ChannelSettings], seeds: np.ndarray,
                          links: np.ndarray, n_steps: int, copies: int) -> np.ndarray:
    """Loss probability of every copy slot, (E, L, T, C), under each episode's model.

    Bernoulli: the target; two-state chains: the state's loss; 4-state: 1 in a lost state and
    0 otherwise.  The drop itself is one uniform per copy below this probability
    (:func:`rules.loss_drops`), the same draw for every model.
    """
    e, n_links = len(seeds), len(links)
    shape = (e, n_links, n_steps, copies)
    p_loss = np.broadcast_to(np.array([s.loss for s in settings], np.float64)[:, None, None, None],
                             shape)
    seed = np.asarray(seeds).astype(np.uint64)[:, None]
    chains = [two_state_params(s) for s in settings]
    two = np.array([c is not None for c in chains], dtype=bool)
    if two.any():
        prm = np.array([c if c is not None else (0.0,) * 5 for c in chains], np.float64)
        bad = two_state_chain(seed, links[None, :], n_steps, prm[:, 0:1], prm[:, 1:2],
                              prm[:, 2:3])
        ge = np.where(bad, prm[:, 4, None, None], prm[:, 3, None, None])[..., None]
        p_loss = np.where(two[:, None, None, None], ge, p_loss)
    four = np.array([s.loss_state is not None for s in settings], dtype=bool)
    if four.any():
        prm = np.array([s.loss_state or (0.0, 1.0, 0.0, 1.0, 0.0) for s in settings], np.float64)
        states = four_state_chain(seed, links[None, :], n_steps, prm[:, None, :])
        lost = ((states == BURST_LOST) | (states == GAP_LOST)).astype(np.float64)[..., None]
        p_loss = np.where(four[:, None, None, None], lost, p_loss)
    return p_loss
