"""Shared-medium contention: every copy an episode puts on the air in one step competes for one
channel, so a second copy is not free (``--contention aloha|csma``).

The step's medium carries ``slots`` packet times (a packet = one copy; default 8, i.e. a
12 800-bit payload at ~2.6 Mbit/s in a 40 ms step).  ``G = n / slots`` is the offered load of
a step with ``n`` contending copies (copies sent and not squeezed out by bandwidth or budget;
a copy later lost to D2 still occupied the medium).  A collided copy is dropped
(:data:`DROP_COLLISION`).  Each copy gets one attempt: the step is its deadline.

* **Slotted ALOHA** (Abramson 1970; Roberts 1972): each copy picks one of the ``slots`` slots
  uniformly (a seeded draw of (seed, link, step, copy)); it survives only alone in its slot.
  With ``n`` copies a copy survives with probability (1 - 1/slots)^(n-1), and the throughput
  tends to ``S = G e^{-G}`` (maximum 1/e at G = 1) as slots grow: the collisions are real,
  the curve emerges (tests/test_contention.py checks it statistically).
* **Non-persistent CSMA** (Kleinrock & Tobagi, "Packet switching in radio channels: part I",
  IEEE Trans. Commun. 23(12), 1975, eq. for unslotted non-persistent CSMA):
  ``S = G e^{-aG} / (G (1 + 2a) + e^{-aG})`` with ``a`` the propagation delay in packet times
  (``csma_a``, default 0.01, the paper's reference value).  An event simulation of sensing and
  back-off per copy is not vectorisable over thousands of episodes; we apply the model's
  per-attempt success probability ``S / G`` to each copy, evaluated at the load of the *other*
  copies, ``G' = (n - 1) / slots`` (a lone copy always gets through, as with ALOHA), with a
  seeded draw.  The throughput of the steady state is then the published curve (tested).

Pure functions of seeded draws, like :mod:`agentcomm.channel.rules`.
"""

from __future__ import annotations

import numpy as np

from agentcomm.channel import rules
from agentcomm.draws import integers, purpose, uniform

P_ALOHA_SLOT = purpose("contention-aloha-slot")
P_CSMA = purpose("contention-csma")

#: Drop reason of a copy that lost the medium (agentcomm.channel.rules.REASONS).
DROP_COLLISION = rules.DROP_COLLISION
#: MAC models by name; 0 is "no contention" in the per-episode code arrays.
MACS = {"aloha": 1, "csma": 2}
DEFAULT_SLOTS = 8
DEFAULT_CSMA_A = 0.01


def aloha_throughput(g) -> np.ndarray:
    """Slotted ALOHA with Poisson offered load ``G``: ``S = G e^{-G}``."""
    g = np.asarray(g, dtype=np.float64)
    return g * np.exp(-g)


def csma_throughput(g, a) -> np.ndarray:
    """Unslotted non-persistent CSMA (Kleinrock & Tobagi 1975):
    ``S = G e^{-aG} / (G (1 + 2a) + e^{-aG})``."""
    g = np.asarray(g, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    return g * np.exp(-a * g) / (g * (1.0 + 2.0 * a) + np.exp(-a * g))


def csma_success(g_others, a) -> np.ndarray:
    """Per-attempt success probability ``S / G`` of non-persistent CSMA at load ``G``."""
    g = np.asarray(g_others, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    return np.exp(-a * g) / (g * (1.0 + 2.0 * a) + np.exp(-a * g))


def collisions(seed, link, step: int, contend: np.ndarray, mac, slots, csma_a) -> np.ndarray:
    """Which contending copies (E, L, C) lose the medium at ``step``.

    ``seed`` (E,), ``link`` (L,) link keys, ``mac`` (E,) codes of :data:`MACS` (0: none),
    ``slots`` (E,) packet times per step, ``csma_a`` (E,) normalised propagation delay.
    """
    contend = np.asarray(contend, dtype=bool)
    e, n_links, c = contend.shape
    mac = np.asarray(mac)
    slots = np.asarray(slots, dtype=np.int64)
    sd = np.asarray(seed, dtype=np.uint64)[:, None, None]
    lk = np.asarray(link, dtype=np.uint64)[None, :, None]
    cp = np.arange(c, dtype=np.uint64)[None, None, :]
    out = np.zeros(contend.shape, dtype=bool)
    aloha = mac == MACS["aloha"]
    if aloha.any():
        slot = integers(slots[:, None, None], sd, P_ALOHA_SLOT, lk, step, cp)
        flat = (np.arange(e)[:, None, None] * slots.max() + slot)[contend]
        count = np.bincount(flat, minlength=e * int(slots.max()))
        busy = np.zeros(contend.shape, dtype=np.int64)
        busy[contend] = count[flat]
        out |= aloha[:, None, None] & contend & (busy > 1)
    csma = mac == MACS["csma"]
    if csma.any():
        n = contend.sum(axis=(1, 2))
        g_others = np.maximum(n - 1, 0) / np.maximum(slots, 1)
        p = csma_success(g_others, np.asarray(csma_a, dtype=np.float64))
        u = uniform(sd, P_CSMA, lk, step, cp)
        out |= csma[:, None, None] & contend & (u >= p[:, None, None])
    return out
