"""The channel as a pure state machine over a batch of episodes: copies in, deliveries out.

One step is ``transmit(t, outgoing)`` then ``deliver(t)``.  The realtime proxy, which holds
each copy on a timer instead of stepping, uses the per-copy form of ``deliver``: ``release``
(a copy reaches its receiver) and ``stale_repeats`` (D5's repeats of a step), with the same
rules and draws; a channel is used in one form or the other, never both.

Everything that does not depend on what is sent (loss draws, Gilbert-Elliott states, delays,
stale phases) is drawn for the whole episode up front; what does (truncation by size, budgets,
which copy a receiver is handed) is decided per step.  The in-process benchmark runs one
``Channel`` over thousands of episodes; the networked proxy runs one per episode in flight,
with the same code and therefore the same decisions (SPEC.md §8).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from agentcomm.channel import biterror, conflict, contention, loss, queue, rules
from agentcomm.channel import delay as delays
from agentcomm.core import Inbox, Outgoing, Topology
from agentcomm.rows import copy_rows
from agentcomm.settings import ChannelSettings
from agentcomm.wire import wire_sizes


@dataclass(frozen=True)
class ChannelParams:
    """Per-episode impairment parameters as arrays (E,), built from settings objects."""

    latency_steps: np.ndarray
    loss: np.ndarray
    gilbert: np.ndarray        # bool: Gilbert-Elliott instead of Bernoulli
    burst: np.ndarray
    capacity_bits: np.ndarray  # inf: no collapse
    budget_bits: np.ndarray    # inf: no budget
    async_max: np.ndarray
    stale_period: np.ndarray   # stale_steps + 1
    conflict: np.ndarray
    mac: np.ndarray | None = None     # contention model code (contention.MACS), 0: none
    slots: np.ndarray | None = None   # contention: packet times per step
    csma_a: np.ndarray | None = None  # contention: CSMA propagation delay in packet times

    @staticmethod
    def from_settings(settings: Sequence[ChannelSettings]) -> ChannelParams:
        # A batch holds few distinct settings objects, each for many seeds: read each once
        # (by identity) and spread the values back.
        slot: dict[int, int] = {}
        distinct: list[ChannelSettings] = []
        where = []
        for s in settings:
            k = slot.setdefault(id(s), len(slot))
            if k == len(distinct):
                distinct.append(s)
            where.append(k)
        index = np.array(where, dtype=np.intp)

        def arr(values, dtype):
            return np.array(list(values), dtype=dtype)[index]

        settings = distinct
        inf = float("inf")
        return ChannelParams(
            latency_steps=arr((s.latency_steps for s in settings), np.int64),
            loss=arr((s.loss for s in settings), np.float64),
            gilbert=arr((s.burst is not None for s in settings), bool),
            burst=arr((s.burst or 0.0 for s in settings), np.float64),
            capacity_bits=arr((inf if s.capacity_bits is None else s.capacity_bits
                               for s in settings), np.float64),
            budget_bits=arr((inf if s.budget_bits is None else s.budget_bits
                             for s in settings), np.float64),
            async_max=arr((s.async_steps for s in settings), np.int64),
            stale_period=arr((s.stale_steps + 1 for s in settings), np.int64),
            conflict=arr((s.conflict for s in settings), np.float64),
            mac=arr((contention.MACS.get(s.contention, 0) for s in settings), np.int64),
            slots=arr((s.slots for s in settings), np.int64),
            csma_a=arr((s.csma_a for s in settings), np.float64),
        )


@dataclass(frozen=True)
class Transmission:
    """The channel's decision for every copy sent in one step, per link: (E, L, C)."""

    reason: np.ndarray   # rules.NOT_SENT / IN_FLIGHT / DROP_*
    kept: np.ndarray     # elements that survive truncation
    arrival: np.ndarray  # delivery step, -1 when dropped or not sent
    n: np.ndarray        # elements the sender put in the copy
    bits: np.ndarray     # bits per element of the copy


@dataclass(frozen=True)
class Delivery:
    """What each link hands its receiver in one step: (E, L) plus content (E, L, D)."""

    present: np.ndarray
    send_step: np.ndarray   # step the handed copy was sent (-1: none)
    copy: np.ndarray
    stale: np.ndarray       # a stale repeat (D5)
    kept: np.ndarray
    arrived: np.ndarray     # copies whose delivery step is now (before stale discards)
    discarded: np.ndarray   # arrivals thrown away by stale memory or superseded by a newer one
    content: np.ndarray


@dataclass(frozen=True)
class Handed:
    """One copy a link hands its receiver: the per-copy form of a :class:`Delivery` row."""

    link: int
    send_step: int
    copy: int
    kept: int
    content: np.ndarray  # (kept,) after D6
    stale: bool          # a stale repeat (D5)


@dataclass
class Load:
    """Communication load, counted as it happens, per episode (E,)."""

    messages: np.ndarray
    payload_bits: np.ndarray
    wire_bytes: np.ndarray


class Channel:
    """Impairs the copies of a batch of ``E`` episodes over a task's topology for ``n_steps``."""

    def __new__(cls, settings: Sequence[ChannelSettings] = (), *args, **kwargs):
        # Settings with a schedule (channel/schedule.py) get a channel whose parameters change
        # at step boundaries; every caller keeps constructing ``Channel``.
        if cls is Channel and any(s.schedule for s in settings):
            from agentcomm.channel.schedule import ScheduledChannel
            return super().__new__(ScheduledChannel)
        return super().__new__(cls)

    def __init__(self, settings: Sequence[ChannelSettings], seeds: np.ndarray, topology: Topology,
                 n_steps: int, copies: int, dim: int) -> None:
        self.params = p = ChannelParams.from_settings(settings)
        self.seeds = np.asarray(seeds, dtype=np.int64)
        e = len(self.seeds)
        if len(p.loss) != e:
            raise ValueError(f"{len(p.loss)} channel settings for {e} episodes")
        self.topology = topology
        self.n_steps, self.copies, self.dim = n_steps, max(copies, 1), dim
        self.link_message = topology.link_message
        self.links = rules.link_key(topology.link_sender, topology.link_receiver)
        L, T, C = topology.n_links, n_steps, self.copies
        seed = self.seeds[:, None, None, None].astype(np.uint64)
        link = self.links[None, :, None, None]
        step = np.arange(T, dtype=np.uint64)[None, None, :, None]
        copy = np.arange(C, dtype=np.uint64)[None, None, None, :]

        # D2: loss probability per copy under each episode's loss model (channel/loss.py).
        p_loss = loss.copy_loss_probability(settings, self.seeds, self.links, T, C)
        self.lost = self._no_loss = np.zeros((e, L, T, C), dtype=bool)
        if (p_loss > 0).any():
            self.lost = rules.loss_drops(seed, link, step, copy, p_loss)
        # D1 + D4
        self.delay = np.broadcast_to(p.latency_steps[:, None, None, None], (e, L, T, C))
        if p.async_max.any():
            self.delay = rules.copy_delays(seed, link, step, copy,
                                           p.latency_steps[:, None, None, None],
                                           p.async_max[:, None, None, None])
        if any(delays.uses_delay_model(s) for s in settings):  # jitter, reordering
            self.delay = delays.copy_delays(settings, self.seeds, self.links, T, C, self.delay)
        # Duplication: a second instance of a copy slot, with its own loss and delay.
        self.dup_arrival: np.ndarray | None = None
        if any(s.duplicate > 0 for s in settings):
            self._dup_made, self._dup_delay = delays.duplicates(settings, self.seeds, self.links,
                                                               T, C, p_loss)
            self.dup_arrival = np.full((e, L, T, C), -1, dtype=np.int64)
        self.max_delay = int(self.delay.max()) if self.delay.size else 0
        # A rate-limited link (channel/queue.py): a copy may wait until the episode ends.
        self._queue_on = any(queue.uses_queue(s) for s in settings)
        if self._queue_on:
            self._capacity = queue.capacities(settings, topology, T, self.seeds)
            self._backlog = np.zeros((e, L))
            self._queue_limit = np.array([np.inf if s.queue_bytes is None else
                                          8.0 * s.queue_bytes for s in settings])
            self._queue_of = queue.queue_of_links(settings, topology)
            self.max_delay += T
        if self.dup_arrival is not None and self._dup_delay.size:
            self.max_delay = max(self.max_delay, int(self._dup_delay.max()))
        # D5: per-receiver phase
        self.stale_on = bool((p.stale_period > 1).any())
        rcv = topology.link_receiver[None, :]
        self.phase = rules.stale_phase(self.seeds[:, None].astype(np.uint64), rcv,
                                       p.stale_period[:, None])
        self._ber = np.array([s.ber for s in settings], np.float64)
        self._ber_on = bool(self._ber.any())
        # Copy slots whose payload (only) took bit flips: their values are corrupted when handed.
        self._flipped = np.zeros((e, L, T, C), dtype=bool) if self._ber_on else None
        self._bits = np.zeros((e, L, T, C), dtype=np.int64) if self._ber_on else None
        self._ber_sent = np.zeros((e, L, T, C)) if self._ber_on else None
        self.conflict_on = bool((p.conflict > 0).any())
        self._conflict_message = np.array([s.conflict_mode == "message" for s in settings], bool)
        self._budget_on = bool(np.isfinite(p.budget_bits).any())
        self._capacity_on = bool(np.isfinite(p.capacity_bits).any())
        self._seed_rank = np.unique(self.seeds, return_inverse=True)[1].reshape(-1)
        self.conflict_thr = rules.conflict_threshold(p.conflict)
        self._contention_on = p.mac is not None and bool(p.mac.any())

        self.arrival = np.full((e, L, T, C), -1, dtype=np.int64)
        self.kept = np.zeros((e, L, T, C), dtype=np.int64)
        # Sent vectors are needed until their last possible delivery, max_delay steps later:
        # a ring of that depth, one row per (slot, episode, message), plus a zero row at the
        # end.  Stale memory keeps its own copy of what it remembers, as a receiver would.
        self.depth = self.max_delay + 1
        # (link i carries message i, for every message: then per-message arrays are per-link)
        self._identity_links = topology.n_links == topology.n_messages and bool(
            (topology.link_message == np.arange(topology.n_links)).all())
        m = topology.n_messages
        # Without delays and with one link per message, this step's vectors are delivered as
        # they are (a mask at most); otherwise one ``take`` from the ring does gather and mask.
        self._direct = self.depth == 1 and self._identity_links
        self._ring = np.zeros((self.depth * e * m + 1 if not self._direct else 1, dim),
                              dtype=np.float32)
        self._current = self._ring[:0]
        self._zero_row = self.depth * e * m
        self._kept_flat = self.kept.reshape(-1)
        self.mem_content = np.zeros((e, L, dim), dtype=np.float32) if self.stale_on else None
        self.mem_kept = np.zeros((e, L), dtype=np.int64)
        self.mem_step = np.full((e, L), -1, dtype=np.int64)
        self.mem_copy = np.zeros((e, L), dtype=np.int64)
        # Per-copy form: the best copy handed on each link at the step ``handed_at`` (a later
        # arrival of an older or higher-index copy in that step is superseded, as in deliver).
        self.handed_at = np.full((e, L), -1, dtype=np.int64)
        self.handed_step = np.full((e, L), -1, dtype=np.int64)
        self.handed_copy = np.zeros((e, L), dtype=np.int64)
        self._size_table: np.ndarray | None = None
        self._index_base: np.ndarray | None = None  # of _copy_index, made at first use
        # Arrivals by step, filled at transmit and read by ``deliver`` (see ``_note_arrivals``).
        # Duplicates arrive as second instances of a slot: those batches scan the window.
        self._due_on = self.dup_arrival is None
        self._due: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._due_now: tuple[int, np.ndarray] = (-1, np.zeros((e, L, C), bool))  # depth 1
        self.load = Load(np.zeros(e, np.int64), np.zeros(e, np.int64), np.zeros(e, np.int64))

    # ------------------------------------------------------------------------------------------
    def transmit(self, t: int, out: Outgoing) -> Transmission:
        """Decide every copy sent at step ``t`` (SPEC order: latency, loss, bandwidth/budget)."""
        p, lm = self.params, self.link_message
        c_out = out.sent.shape[-1]
        if c_out > self.copies:
            raise ValueError(f"method sent {c_out} copies but declared copies={self.copies}")
        e, L = len(self.seeds), len(self.links)
        if c_out == self.copies:
            sent, n, bits = (a if self._identity_links else a[:, lm]
                             for a in (out.sent, out.n, out.bits))
        else:
            sent = np.zeros((e, L, self.copies), dtype=bool)
            n = np.zeros((e, L, self.copies), dtype=np.int64)
            bits = np.zeros((e, L, self.copies), dtype=np.int64)
            sent[..., :c_out] = out.sent[:, lm]
            n[..., :c_out] = out.n[:, lm]
            bits[..., :c_out] = out.bits[:, lm]
        n = np.where(sent, n, 0)

        if self._budget_on:
            kept = rules.kept_by_budget(n, bits, sent, p.budget_bits[:, None])
            squeeze = rules.DROP_BUDGET
            if self._capacity_on:
                # A batch may mix budget episodes with bandwidth-collapse ones (one settings
                # object never has both): each episode keeps its own rule and drop reason.
                has_budget = np.isfinite(p.budget_bits)[:, None, None]
                kept = np.where(has_budget, kept,
                                rules.kept_by_capacity(n, bits, p.capacity_bits[:, None, None]))
                squeeze = np.where(has_budget, rules.DROP_BUDGET, rules.DROP_BANDWIDTH)
        elif not self._capacity_on:
            kept, squeeze = n, rules.DROP_BANDWIDTH
        else:
            kept = rules.kept_by_capacity(n, bits, p.capacity_bits[:, None, None])
            squeeze = rules.DROP_BANDWIDTH
        reason = np.where(sent, rules.IN_FLIGHT, rules.NOT_SENT)
        # Steps of a batch without loss draws (the array made at init, never replaced by a
        # recording) or without a size rule (kept is n: nothing is squeezed) skip those masks.
        lost = None if self.lost is self._no_loss else self.lost[:, :, t] & sent
        if lost is not None:
            reason = np.where(lost, rules.DROP_LOSS, reason)
        squeezed = None
        if self._budget_on or self._capacity_on:
            squeezed = sent & (kept == 0) & (n > 0)
            if lost is not None:
                squeezed &= ~lost
            reason = np.where(squeezed, squeeze, reason)
        extra = 0
        if self._queue_on:  # a rate-limited link: copies wait in its queue or are dropped
            entered = sent & ~((kept == 0) & (n > 0))
            sizes = 8 * wire_sizes(np.where(entered, kept, 0), np.where(entered, bits, 0))
            acc, extra, self._backlog = queue.enqueue(self._backlog, self._capacity[:, :, t:],
                                                      sizes, entered, self._queue_limit,
                                                      self._queue_of)
            reason = np.where(entered & ~acc, rules.DROP_QUEUE, reason)
        if self._ber_on:  # bit errors on the wire message: a header hit is a rejection
            reason = self._bit_errors_at_send(t, reason, kept, bits)
        if self._contention_on:
            # Shared medium: every copy on the air this step contends, lost ones included
            # (copies squeezed out by bandwidth or budget, or refused by a full queue, are not).
            air = sent & (reason != rules.DROP_QUEUE)
            if squeezed is not None:
                air &= ~squeezed
            hit = contention.collisions(self.seeds, self.links, t, air, p.mac, p.slots,
                                        p.csma_a)
            reason = np.where(hit & (reason == rules.IN_FLIGHT), rules.DROP_COLLISION, reason)
        ok = reason == rules.IN_FLIGHT
        arrival = np.where(ok, t + self.delay[:, :, t] + extra, -1)
        self.arrival[:, :, t] = arrival
        if self._due_on:  # (a copy later than max_delay would never be in the window)
            self._note_arrivals(t, ok & (arrival <= t + self.max_delay), arrival)
        if self.dup_arrival is not None:  # the network's second instance of a passed copy
            passed = sent & self._dup_made[:, :, t]
            if squeezed is not None:
                passed &= ~squeezed
            self.dup_arrival[:, :, t] = np.where(passed, t + self._dup_delay[:, :, t], -1)
        self.kept[:, :, t] = kept
        if self._ber_on:
            self._bits[:, :, t] = bits
            self._ber_sent[:, :, t] = self._ber[:, None, None]
        if self._direct:
            self._current = out.content  # nothing is delayed: deliveries are this step's copies
        else:
            e_m = e * self.topology.n_messages
            slot = (t % self.depth) * e_m
            self._ring[slot : slot + e_m] = out.content.reshape(e_m, self.dim)

        self.load.messages += sent.sum(axis=(1, 2))
        self.load.payload_bits += (n * bits).sum(axis=(1, 2))
        self.load.wire_bytes += np.where(sent, self._wire_sizes(n, bits), 0).sum(axis=(1, 2))
        return Transmission(reason, kept, arrival, n, bits)

    # ------------------------------------------------------------------------------------------
    def deliver(self, t: int) -> Delivery:
        """The copy each link hands its receiver at step ``t``.

        Of the copies due now, the newest (latest send step, then lowest copy index) is handed;
        older ones are superseded.  Under stale memory (D5) only refresh steps let arrivals
        through and remember them; other steps hand the remembered copy again (stale repeat).
        """
        if self._due_on:
            present, send_step, copy, arrived = self._take_arrivals(t)
        else:
            present, send_step, copy, arrived = self._scan_arrivals(t)
        stale = np.zeros_like(present)
        discarded = arrived - present.astype(np.int64)

        kept = np.where(present, self._kept_flat.take(self._copy_index(send_step, copy)), 0)
        # D6 alone writes a new array (rules.apply_conflict): the copy of this step's vectors
        # is made only if it turns out nothing was corrupted.
        borrow = self.conflict_on and not self.stale_on and not self._ber_on
        content = self._content(present, send_step, kept, borrow=borrow)
        if self._ber_on:
            content = self._bit_errors_at_delivery(content, present, send_step, copy, kept)
        if self.stale_on:
            refresh = rules.is_refresh(t, self.phase, self.params.stale_period[:, None])
            update = refresh & present
            if update.any():
                copy_rows(self.mem_content, content, update)
            self.mem_step = np.where(update, send_step, self.mem_step)
            self.mem_copy = np.where(update, copy, self.mem_copy)
            self.mem_kept = np.where(update, kept, self.mem_kept)
            # Once a receiver has a model of a sender it is always handed that model, except
            # at a refresh step that brought something new.  Episodes without stale memory
            # (period 1) never repeat: nothing arrived means nothing is handed.
            fresh = update
            repeat = ~fresh & (self.mem_step >= 0) & (self.params.stale_period[:, None] > 1)
            discarded = np.where(refresh, discarded, arrived)
            present = fresh | repeat
            send_step = np.where(fresh, send_step, np.where(repeat, self.mem_step, -1))
            copy = np.where(fresh, copy, np.where(repeat, self.mem_copy, 0))
            kept = np.where(fresh, kept, np.where(repeat, self.mem_kept, 0))
            # Row-wise: fresh rows keep what arrived, the others get the memory or nothing.
            copy_rows(content, self.mem_content, repeat)
            content[~fresh & ~repeat] = 0.0
            stale = repeat
        if self.conflict_on:
            content = self._conflict(content, present, kept, np.maximum(send_step, 0), copy)
            if content is self._current:  # borrowed and untouched: never hand it out
                content = content.copy()
        return Delivery(present, send_step, copy, stale, kept, arrived, discarded, content)

    def _scan_arrivals(self, t: int):
        """(present, send_step, copy, arrived) per link at ``t`` from the window of arrival
        steps of every copy that can still be due: the newest copy due now wins."""
        lo = max(0, t - self.max_delay)
        window = self.arrival[:, :, lo : t + 1]           # (E, L, W, C)
        hit = window == t
        arrived = hit.sum(axis=(-1, -2))
        if self.dup_arrival is not None:  # both instances of a copy count as arrivals
            dup_hit = self.dup_arrival[:, :, lo : t + 1] == t
            arrived = arrived + dup_hit.sum(axis=(-1, -2))
            hit = hit | dup_hit
        any_c = hit.any(axis=-1)                           # (E, L, W)
        present = any_c.any(axis=-1)
        w = any_c.shape[-1]
        s_idx = w - 1 - np.argmax(any_c[..., ::-1], axis=-1)
        c_idx = np.argmax(np.take_along_axis(hit, s_idx[..., None, None], axis=2)[..., 0, :],
                          axis=-1)
        return present, np.where(present, lo + s_idx, -1), np.where(present, c_idx, 0), arrived

    def _note_arrivals(self, t: int, ok: np.ndarray, arrival: np.ndarray) -> None:
        """Count this step's copies at their arrival steps and make each the newest there.

        A ring of ``depth`` arrival steps per link: the copies pending at step ``t`` arrive at
        ``t .. t + max_delay``, distinct modulo ``depth``.  A copy sent now has the latest
        send step of any copy noted so far, so it replaces the newest of its arrival step;
        of this step's copies the lowest index is written last and wins.  This is what
        :meth:`_scan_arrivals` finds, without scanning the window every step.
        """
        if self.depth == 1:
            # Every copy in flight arrives in its own step: keep this step's decisions as
            # they are (what the ring would hold, read at once by ``_take_arrivals``).
            self._due_now = (t, ok)
            return
        el = ok.shape[0] * ok.shape[1]
        if self._due is None:
            # One slot more than ``depth``: copies not in flight are written there, never read.
            shape = (self.depth + 1,) + ok.shape[:2]
            self._due = (np.zeros(shape, np.int64), np.full(shape, -1, np.int64),
                         np.zeros(shape, np.int64))
            self._due_base = np.arange(el).reshape(ok.shape[:2])
        count, step, copy = (a.reshape(-1) for a in self._due)
        # Flat (slot, episode, link) index per copy; (episode, link) are distinct within one
        # copy index, so no index repeats in one assignment.
        flat = np.where(ok, arrival % self.depth, self.depth) * el + self._due_base[..., None]
        for c in range(ok.shape[-1] - 1, -1, -1):
            idx = flat[..., c]
            count[idx] += 1
            step[idx] = t
            copy[idx] = c

    def _take_arrivals(self, t: int):
        """(present, send_step, copy, arrived) per link at ``t`` from the noted arrivals; the
        slot is emptied for the arrival step ``t + depth``."""
        if self.depth == 1:
            sent_at, ok = self._due_now
            if sent_at == t:
                self._due_now = (-1, ok)  # read once, as a ring slot is emptied
                arrived = np.count_nonzero(ok, axis=-1)
                present = arrived > 0
                # Of one step's copies the lowest index is the newest (see _note_arrivals).
                copy = ok.argmax(axis=-1) if ok.shape[-1] > 1 else np.zeros(arrived.shape,
                                                                           np.int64)
                return present, np.where(present, t, -1), copy, arrived
        if self._due is None:  # nothing was ever transmitted
            e, L = len(self.seeds), len(self.links)
            zero = np.zeros((e, L), np.int64)
            return zero.astype(bool), np.full((e, L), -1, np.int64), zero, zero.copy()
        count, step, copy = self._due
        s = t % self.depth
        arrived = count[s].copy()
        count[s] = 0
        present = arrived > 0
        return present, np.where(present, step[s], -1), np.where(present, copy[s], 0), arrived

    def _bit_errors_at_send(self, t, reason, kept, bits):
        """Reject copies whose header or framing took a flip; remember payload-only flips."""
        e, L, C = reason.shape
        fly = reason == rules.IN_FLIGHT
        n_bits = 8 * wire_sizes(np.where(fly, kept, 0), np.where(fly, bits, 0))
        seed = self.seeds.astype(np.uint64)[:, None, None]
        pos = biterror.flip_positions(seed, self.links[None, :, None], np.uint64(t),
                                      np.arange(C, dtype=np.uint64)[None, None, :], n_bits,
                                      np.where(fly, self._ber[:, None, None], 0.0))
        bad = fly & biterror.rejected(pos, np.where(fly, kept, 0), np.where(fly, bits, 0))
        self._flipped[:, :, t] = fly & ~bad & (pos >= 0).any(axis=-1)
        return np.where(bad, rules.DROP_CORRUPT, reason)

    def _bit_errors_at_delivery(self, content, present, send_step, copy, kept):
        """The values a receiver decodes from the handed copies that took payload flips."""
        rows = present & self._flipped.reshape(-1).take(self._copy_index(send_step, copy))
        if not rows.any():
            return content
        ei, li = np.nonzero(rows)
        s, c, k = send_step[ei, li], copy[ei, li], kept[ei, li]
        idx = self._copy_index(send_step, copy)[ei, li]
        b = self._bits.reshape(-1).take(idx)
        pos = biterror.flip_positions(self.seeds[ei].astype(np.uint64), self.links[li],
                                      s.astype(np.uint64), c.astype(np.uint64),
                                      8 * wire_sizes(k, b), self._ber_sent.reshape(-1).take(idx))
        content = content.copy()
        content[ei, li] = biterror.corrupt_rows(content[ei, li], k, b, pos)
        return content

    def _wire_sizes(self, n: np.ndarray, bits: np.ndarray) -> np.ndarray:
        """:func:`agentcomm.wire.wire_sizes` by table lookup: a step's copies have at most
        ``dim`` elements at 0, 4 or 32 bits, and the table is made by ``wire_sizes`` itself.
        Anything outside the table goes to ``wire_sizes``, which raises as it always did."""
        if self._size_table is None:
            table = np.full((33, self.dim + 1), -1, dtype=np.int64)
            for b in (4, 32):
                table[b] = wire_sizes(np.arange(self.dim + 1), b)
            table[0, 0] = wire_sizes(0, 0)
            self._size_table = table
        if (n.size and n.min() >= 0 and n.max() <= self.dim and bits.min() >= 0
                and bits.max() <= 32):
            sizes = self._size_table[bits, n]
            if sizes.min() >= 0:
                return sizes
        return wire_sizes(n, bits)

    # -- per copy (the realtime proxy) ---------------------------------------------------------
    def release(self, e: int, link: int, t: int, send_step: int, copy: int,
                values: np.ndarray) -> Handed | None:
        """A copy that :meth:`transmit` put in flight reaches its receiver during the
        receiver's step ``t``: what ``deliver(t)`` does to it, for this one copy.

        ``values`` are the elements the sender put in it.  Of the copies reaching a link in
        one step the newest (latest send step, then lowest copy index) wins: a copy that loses
        to one already handed is superseded (None).  Under stale memory (D5) only a refresh
        step lets it through, and remembers it; D6 corrupts it by its identity.
        """
        kept = int(self.kept[e, link, send_step, copy])
        if self.handed_at[e, link] == t and (send_step, -copy) <= (
                int(self.handed_step[e, link]), -int(self.handed_copy[e, link])):
            return None
        period = int(self.params.stale_period[e])
        if period > 1 and not rules.is_refresh(t, self.phase[e, link], period):
            return None
        content = np.zeros(self.dim, dtype=np.float32)
        content[:kept] = np.asarray(values, dtype=np.float32)[:kept]
        if self._ber_on:  # the values its receiver decodes after payload bit flips
            content = self._one_copy(
                lambda c, p, k, s, cp: self._bit_errors_at_delivery(c, p, s, cp, k),
                e, link, send_step, copy, kept, content)
        self.handed_at[e, link], self.handed_step[e, link] = t, send_step
        self.handed_copy[e, link] = copy
        if self.stale_on:
            self.mem_content[e, link] = content
            self.mem_step[e, link], self.mem_copy[e, link] = send_step, copy
            self.mem_kept[e, link] = kept
        return Handed(link, send_step, copy, kept,
                      self._conflict_copy(e, link, send_step, copy, kept, content)[:kept],
                      stale=False)

    def stale_repeats(self, e: int, t: int, arriving: Collection[int] = ()) -> list[Handed]:
        """D5 at step ``t``: the remembered copy of every link of episode ``e`` that is not
        refreshed at ``t``, handed again, as :meth:`deliver` hands it.  A link is refreshed
        when ``t`` is one of its refresh steps and a copy reaches it in the step: ``arriving``
        names those links (the caller's schedule knows them; call this before the step's
        releases, which then update the memory)."""
        period = int(self.params.stale_period[e])
        if not self.stale_on or period <= 1:
            return []
        due = np.zeros(len(self.links), dtype=bool)
        due[list(arriving)] = True
        fresh = rules.is_refresh(t, self.phase[e], period) & due
        out = []
        for li in np.flatnonzero((self.mem_step[e] >= 0) & ~fresh):
            step, c, kept = (int(self.mem_step[e, li]), int(self.mem_copy[e, li]),
                             int(self.mem_kept[e, li]))
            content = self._conflict_copy(e, int(li), step, c, kept, self.mem_content[e, li])
            out.append(Handed(int(li), step, c, kept, content[:kept], stale=True))
        return out

    def _conflict_copy(self, e: int, link: int, send_step: int, copy: int, kept: int,
                       content: np.ndarray) -> np.ndarray:
        """D6 on one copy (its draws depend on its identity only, as in :meth:`_conflict`)."""
        if not self.conflict_on or self.params.conflict[e] <= 0:
            return content.copy()
        return self._one_copy(self._conflict, e, link, send_step, copy, kept, content)

    def _one_copy(self, rows_fn, e: int, link: int, send_step: int, copy: int, kept: int,
                  content: np.ndarray) -> np.ndarray:
        """``rows_fn(content, present, kept, send_step, copy)`` (a per-row step of
        :meth:`deliver`) applied to one copy, as the only row present."""
        n, L = len(self.seeds), len(self.links)
        rows = np.zeros((n, L, self.dim), dtype=np.float32)
        rows[e, link] = content
        present = np.zeros((n, L), dtype=bool)
        present[e, link] = True
        keptv = np.zeros((n, L), dtype=np.int64)
        keptv[e, link] = kept
        step = np.zeros((n, L), dtype=np.int64)
        step[e, link] = send_step
        copies = np.zeros((n, L), dtype=np.int64)
        copies[e, link] = copy
        return rows_fn(rows, present, keptv, step, copies)[e, link]

    def _copy_index(self, send_step: np.ndarray, copy: np.ndarray) -> np.ndarray:
        """Flat index of (e, l, s, c) into the (E, L, T, C) decision arrays."""
        e, L = send_step.shape
        base = self._index_base
        if base is None or base.shape != (e, L):
            base = self._index_base = (np.arange(e)[:, None] * L + np.arange(L)[None, :]) \
                * self.n_steps
        return (base + np.maximum(send_step, 0)) * self.copies + copy

    def _content(self, present, send_step, kept, borrow: bool = False) -> np.ndarray:
        """Gather the handed copies' vectors with one ``take`` (the hot path of a sweep): rows
        with nothing handed point at a zero row, and only truncated rows are masked.  With
        ``borrow``, this step's vectors themselves when they are handed unchanged (the caller
        copies them unless it replaces them)."""
        e, L = present.shape
        if self._direct and borrow and present.all() and not (kept < self.dim).any():
            return self._current
        if self._direct:
            # A copy, then whole rows zeroed: far cheaper than a broadcast multiply or where.
            content = self._current.copy()
            if not present.all():
                content[~present] = 0.0
            self._truncate(content, present, kept)
            return content
        m = self.topology.n_messages
        slot = np.maximum(send_step, 0) % self.depth
        row = (slot * e + np.arange(e)[:, None]) * m + self.link_message[None, :]
        row = np.where(present, row, self._zero_row)
        content = self._ring.take(row, axis=0)
        self._truncate(content, present, kept)
        return content

    def _truncate(self, content: np.ndarray, present: np.ndarray, kept: np.ndarray) -> None:
        """Elements past ``kept`` of the handed rows multiplied by zero, in place (D3 and the
        budget keep a prefix).  Rows are grouped by their kept count, which takes few values
        per batch, so only the dropped tails are touched."""
        short = present & (kept < self.dim)
        if not short.any():
            return
        rows = np.flatnonzero(short)
        k = kept.reshape(-1)[rows]
        flat = content.reshape(-1, self.dim)
        order = np.argsort(k, kind="stable")
        values, starts = np.unique(k[order], return_index=True)
        for v, group in zip(values, np.split(rows[order], starts[1:]), strict=True):
            flat[group, v:] *= np.float32(0)

    def _conflict(self, content, present, kept, send_step, copy):
        """D6 on the handed copies.  Draws depend on the copy's identity (link, send step,
        copy), so a stale repeat carries the same corruption as the first time it was handed."""
        rows = present & (self.params.conflict[:, None] > 0)
        if not rows.any():
            return content
        if self._conflict_message.any():  # the per-message reading (channel/conflict.py)
            content, rows = self._conflict_per_message(content, rows, kept, send_step, copy)
            if not rows.any():
                return content
        e, L = present.shape
        # Episodes of one batch often share a seed (the same 30 seeds at every severity), so
        # hash each distinct copy identity once and spread the draws back.
        key = ((self._seed_rank[:, None] * L + np.arange(L)[None, :]) * self.n_steps
               + send_step) * self.copies + copy
        key = np.where(rows, key, -1)
        uniq, first, inv = np.unique(key.reshape(-1), return_index=True, return_inverse=True)
        ei, li = np.divmod(first, L)
        draws = rules.conflict_draws(
            self.seeds[ei].astype(np.uint64)[:, None], self.links[li][:, None],
            send_step[ei, li].astype(np.uint64)[:, None], copy[ei, li].astype(np.uint64)[:, None],
            np.arange(self.dim, dtype=np.uint64)[None, :])
        draws = draws[inv.reshape(e, L)]
        thr = np.where(rows, self.conflict_thr[:, None], 0)
        seed = np.broadcast_to(self.seeds.astype(np.uint64)[:, None], (e, L))
        link = np.broadcast_to(self.links[None, :], (e, L))
        return rules.apply_conflict(content, kept, draws, thr, seed, link,
                                    send_step.astype(np.uint64), copy.astype(np.uint64))

    def _conflict_per_message(self, content, rows, kept, send_step, copy):
        """D6 per message on the rows of message-mode episodes; returns the content and the
        rows left for the element rule."""
        msg = rows & self._conflict_message[:, None]
        e, L = rows.shape
        seed = np.broadcast_to(self.seeds.astype(np.uint64)[:, None], (e, L))
        link = np.broadcast_to(self.links[None, :], (e, L))
        hit = msg & conflict.message_hit(seed, link, send_step.astype(np.uint64),
                                         copy.astype(np.uint64), self.params.conflict[:, None])
        if hit.any():
            content = content.copy()
            content[hit] = conflict.corrupt_rows(content[hit], kept[hit], seed[hit], link[hit],
                                                 send_step[hit], copy[hit])
        return content, rows & ~msg

    # ------------------------------------------------------------------------------------------
    def inbox(self, d: Delivery) -> Inbox:
        """Arrange a delivery by receiver: (E, R, K[, D]) over each receiver's incoming links."""
        topo = self.topology
        e = len(self.seeds)
        stamp = np.where(d.present, d.send_step % 65536, 0)
        if topo.inbox_is_reshape:
            r, k = topo.inbox_links.shape
            return Inbox(present=d.present.reshape(e, r, k), stamp=stamp.reshape(e, r, k),
                         stale=d.stale.reshape(e, r, k), n=d.kept.reshape(e, r, k),
                         content=d.content.reshape(e, r, k, self.dim))
        table = topo.inbox_links
        if topo.n_links == 0:  # e.g. CP with one agent: no link, nothing is ever handed
            shape = (e,) + table.shape
            return Inbox(present=np.zeros(shape, bool), stamp=np.zeros(shape, np.int64),
                         stale=np.zeros(shape, bool), n=np.zeros(shape, np.int64),
                         content=np.zeros(shape + (self.dim,), np.float32))
        valid = table >= 0
        idx = np.where(valid, table, 0)
        present = d.present[:, idx] & valid[None]
        content = np.where(present[..., None], d.content[:, idx], 0.0).astype(np.float32)
        return Inbox(present=present, stamp=np.where(present, stamp[:, idx], 0),
                     stale=d.stale[:, idx] & valid[None], n=np.where(present, d.kept[:, idx], 0),
                     content=content)
