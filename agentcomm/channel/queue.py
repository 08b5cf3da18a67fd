"""A rate-limited link with a drop-tail queue, per link: copies wait for capacity.

The real-network counterpart to D3's truncation (both stay): instead of cutting a copy, the
link carries ``capacity[t]`` bits in step ``t`` (a constant ``--rate-bps`` or a Mahimahi trace,
channel/trace.py) and the copies that do not fit wait in a FIFO queue, so their delay grows.
A copy is dropped (reason ``queue``) when the bits already waiting plus its own exceed the
queue limit (``--queue-bytes``; unlimited when absent).  Every link has its own queue, or with
``--link-share sender`` all links of one sender share one (one radio for all its messages).

The queue is a fluid FIFO in step units.  Copies enter at their send step in copy order, with
their wire size (header and body, :func:`agentcomm.wire.wire_sizes`).  Copy ``c`` leaves when
the capacity from step ``t`` on covers the backlog ahead of it plus itself; it waits ``k``
extra steps, the smallest ``k`` with ``cap[t] + ... + cap[t + k] >= backlog + bits ahead +
own bits``.  Capacity not used in a step is lost (an empty queue cannot bank it), as on
``mm-link``.  Every copy put on the wire enters the queue, including copies the link then loses
or corrupts (loss happens on the link, after the queue; a copy lost in transit still used its
capacity, as with the bit budget).  Nothing here is random but a trace's start under
``trace_start="random"``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agentcomm.channel import rules
from agentcomm.channel.trace import OPPORTUNITY_BYTES, opportunities_per_step
from agentcomm.core import Topology
from agentcomm.draws import integers, purpose
from agentcomm.settings import ChannelSettings
from agentcomm.wire import COORDINATOR

P_TRACE_START = purpose("trace-start")


def uses_queue(s: ChannelSettings) -> bool:
    return s.rate_bps is not None or s.trace_up is not None or s.trace_down is not None


def link_capacity(s: ChannelSettings, topology: Topology, n_steps: int, seed: int = 0
                  ) -> np.ndarray:
    """Bits each link can carry in each step, (L, T): the trace of the link's direction (links
    sent by the coordinator go *down* to an agent, links sent by an agent go *up*), else the
    constant rate, else unlimited (inf).

    A trace starts at its beginning, as ``mm-link`` does (``trace_start="zero"``), or, with
    ``"random"``, at a seeded offset per (episode, link), so links and episodes see different
    stretches of one trace (agents in different places) while a run stays reproducible.
    """
    n_links = topology.n_links
    cap = np.full((n_links, n_steps), np.inf)
    if s.rate_bps is not None:
        cap[:] = s.rate_bps * s.step_ms / 1000.0
    down = np.asarray(topology.link_sender) == COORDINATOR
    links = rules.link_key(topology.link_sender, topology.link_receiver)
    for trace, rows in ((s.trace_down, down), (s.trace_up, ~down)):
        if trace is None or not rows.any():
            continue
        if s.trace_start == "random":
            offsets = integers(int(trace[-1]), np.uint64(seed), P_TRACE_START, links)
            for li in np.flatnonzero(rows):
                per_step = opportunities_per_step(trace, n_steps, s.step_ms,
                                                  int(offsets[li]))
                cap[li] = per_step * OPPORTUNITY_BYTES * 8
        else:
            per_step = opportunities_per_step(trace, n_steps, s.step_ms) * OPPORTUNITY_BYTES * 8
            cap[rows] = per_step[None, :]
    return cap


def capacities(settings: Sequence[ChannelSettings], topology: Topology, n_steps: int,
               seeds: Sequence[int] | np.ndarray) -> np.ndarray:
    """(E, L, T) capacity in bits, inf where an episode has no rate limit."""
    cache: dict[tuple[ChannelSettings, int], np.ndarray] = {}
    out = np.empty((len(settings), topology.n_links, n_steps))
    for e, s in enumerate(settings):
        key = (s, int(seeds[e]) if s.trace_start == "random" else 0)
        if key not in cache:
            cache[key] = link_capacity(s, topology, n_steps, key[1]) if uses_queue(s) else (
                np.full((topology.n_links, n_steps), np.inf))
        out[e] = cache[key]
    return out


def queue_of_links(settings: Sequence[ChannelSettings], topology: Topology) -> np.ndarray:
    """(E, L): the queue each link's copies join, named by a link index.  ``link_share="link"``
    gives every link its own; ``"sender"`` makes all links of one sender share the queue (and
    the capacity) of its first link, as one radio or uplink carrying all its messages."""
    n_links = topology.n_links
    own = np.arange(n_links)
    senders = np.asarray(topology.link_sender)
    first = np.array([int(np.flatnonzero(senders == senders[li])[0]) for li in range(n_links)],
                     dtype=np.int64)
    return np.stack([first if s.link_share == "sender" else own for s in settings]) if len(
        settings) else np.zeros((0, n_links), np.int64)


def enqueue(backlog: np.ndarray, cap_ahead: np.ndarray, sizes: np.ndarray, entered: np.ndarray,
            limit_bits: np.ndarray, queue_of: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of every queue.

    ``backlog`` (E, Q) bits waiting at the start of the step; ``cap_ahead`` (E, Q, W) capacity
    of this step and the ones after it; ``sizes`` and ``entered`` (E, L, C) the copies put on
    the links, in copy order; ``limit_bits`` (E,) the queue limit (inf: none); ``queue_of``
    (E, L) the queue of each link (None: link l uses queue l).  A shared queue takes its links'
    copies in link order, each link's in copy order.  Returns (accepted (E, L, C), extra steps
    of waiting (E, L, C) -- W or more means not before the window ends -- and the backlog at the
    start of the next step (E, Q)).
    """
    sizes = np.where(entered, sizes, 0).astype(np.float64)
    e, n_links, n_copies = sizes.shape
    accepted = np.zeros(sizes.shape, dtype=bool)
    ahead = backlog.astype(np.float64).copy()
    limit = np.asarray(limit_bits, dtype=np.float64)[:, None]
    depart = np.zeros(sizes.shape, dtype=np.float64)
    if queue_of is None or (queue_of == np.arange(n_links)[None, :]).all():
        for c in range(n_copies):                  # every link its own queue: vectorised
            ok = entered[..., c] & (ahead + sizes[..., c] <= limit)
            ahead = ahead + np.where(ok, sizes[..., c], 0.0)
            accepted[..., c] = ok
            depart[..., c] = ahead
        cap_link = cap_ahead
    else:
        rows = np.arange(e)
        for li in range(n_links):                  # shared queues: in link order
            q = queue_of[:, li]
            for c in range(n_copies):
                cur = ahead[rows, q]
                ok = entered[:, li, c] & (cur + sizes[:, li, c] <= limit[:, 0])
                ahead[rows, q] = cur + np.where(ok, sizes[:, li, c], 0.0)
                accepted[:, li, c] = ok
                depart[:, li, c] = ahead[rows, q]
        cap_link = np.take_along_axis(cap_ahead, queue_of[:, :, None], axis=1)
    served = np.cumsum(cap_link, axis=-1)                          # (E, L, W)
    extra = (served[:, :, None, :] < depart[..., None]).sum(axis=-1)
    extra = np.where(accepted, extra, 0)
    first = cap_ahead[..., 0] if cap_ahead.shape[-1] else np.zeros_like(ahead)
    return accepted, extra.astype(np.int64), np.maximum(ahead - first, 0.0)
