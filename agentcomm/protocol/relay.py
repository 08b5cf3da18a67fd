"""Per-key-expression impairment of opaque samples: what the bridge does with each sample, pure.

The bridge (``agentcomm bridge``) forwards samples between two Zenoh networks; this module
decides, for each sample, whether it is delivered and after how long, with the benchmark's own
channel rules (agentcomm/channel/, agentcomm/draws.py), never a second copy of them:

* A *rule group* is a key expression and a :class:`~agentcomm.settings.ChannelSettings`.  Every
  group whose key expression matches a sample's key applies, in the order given, as links in
  series: the sample is dropped if any of them drops it, and their delays add.  A key no group
  matches passes unimpaired or is blocked (``unmatched``).
* The benchmark's "step" of a draw is, here, the sample counter of one (direction, group, key):
  sample ``n`` on key ``k`` is drawn from keys (seed, purpose, link, n, copy 0), where ``link``
  is a stable 32-bit id of (direction, group, key).  So a decision is a pure function of the
  seed and the sample's position in its key's stream, whatever the timing, and a test can
  recompute it exactly (:func:`decisions_for`).
* Loss: Bernoulli, Gilbert-Elliott (both readings of ``--burst``), gemodel, 4-state, one chain
  per link moving once per sample (channel/loss.py).  Latency and jitter: ``latency_ms +
  jitter_ms * X`` in milliseconds (channel/delay.py's standardised X, correlation along the
  samples), not rounded to steps; reordering sends a sample at once.
* Rate with a queue (``rate_bps``, traces, ``queue_bytes``): one drop-tail fluid FIFO per
  (direction, group), shared by the group's keys (one radio), run by channel/queue.py's
  ``enqueue`` in 1 ms steps on the injected clock; the direction A->B uses ``trace_up``,
  B->A ``trace_down``.
* Schedules: the change in force at the bridge's step ``floor(elapsed_ms / step_ms)``.

Chains are computed by the channel's own vectorised functions over the first N samples and
recomputed for 2N when a stream outgrows them (amortised O(1) per sample, exact).  Nothing here
does I/O or reads a clock of its own: ``clock()`` (seconds) is injected, so the rules are tested
in virtual time.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from agentcomm.channel import delay as delay_model
from agentcomm.channel import loss as loss_model
from agentcomm.channel import rules
from agentcomm.channel.queue import enqueue
from agentcomm.channel.trace import OPPORTUNITY_BYTES, opportunities_per_step
from agentcomm.draws import uniform
from agentcomm.settings import ChannelSettings

#: Directions of the bridge.
A_TO_B, B_TO_A = "a->b", "b->a"
DIRECTIONS = (A_TO_B, B_TO_A)
#: Decisions' reasons.
DELIVERED, LOSS, QUEUE, BLOCKED = "delivered", "loss", "queue", "blocked"
#: How late (ms past its intended time) a forwarded sample may be before the host, not the
#: channel, is blamed: the fidelity monitor's tolerance (protocol/fidelity.py's LatenessMeter
#: default, the proxy's slack at the default 40 ms step).
LATE_MS = 10.0
#: Queue time resolution: the fluid FIFO moves in 1 ms steps.
QUEUE_STEP_MS = 1.0
_FIRST_CHAIN = 1024


class RelayError(ValueError):
    """A rule group the bridge cannot apply; the message names the flag to change."""


@dataclass(frozen=True)
class RuleGroup:
    """One ``--impair KEYEXPR`` group: the key expression and the channel its samples cross."""

    keyexpr: str
    channel: ChannelSettings

    def __post_init__(self) -> None:
        c = self.channel
        for name, flag in (("bandwidth", "--bandwidth"), ("budget", "--budget"),
                           ("async_steps", "--async-steps"), ("stale_steps", "--stale-steps"),
                           ("conflict", "--conflict"), ("duplicate", "--duplicate"),
                           ("ber", "--ber")):
            if getattr(c, name) not in (0, 0.0, None):
                raise RelayError(f"{flag} changes message contents or agent steps, which an "
                                 f"opaque bridge cannot do: drop it from --impair {self.keyexpr}")
        if c.schedule is not None:
            for change in c.schedule:
                for name, _ in change.values:
                    if name in ("bandwidth", "budget", "async_steps", "stale_steps",
                                "conflict", "duplicate", "ber"):
                        raise RelayError(f"the schedule of --impair {self.keyexpr} changes "
                                         f"{name!r}, which the bridge cannot apply")


@dataclass(frozen=True)
class Decision:
    """What happens to one sample: delivered or dropped (and why), after how long."""

    direction: str
    key: str
    index: int                     # the sample's position in its key's stream (per direction)
    size: int                      # payload bytes
    groups: tuple[int, ...]        # the rule groups that applied, in order
    reason: str                    # delivered | loss | queue | blocked
    delay_ms: float                # from arrival at the bridge to delivery (0 when dropped)
    queue_ms: float = 0.0          # of which waiting in a rate queue

    @property
    def delivered(self) -> bool:
        return self.reason == DELIVERED


def link_id(direction: str, group: int, key: str) -> int:
    """Stable 32-bit id of (direction, group, key): the ``link`` key of the draws."""
    return zlib.crc32(f"{direction}\0{group}\0{key}".encode())


@dataclass
class _Chain:
    """Per-sample values of one link computed over a prefix, extended by doubling."""

    make: Callable[[int], np.ndarray]
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def at(self, n: int):
        if n >= len(self.values):
            size = max(_FIRST_CHAIN, len(self.values))
            while size <= n:
                size *= 2
            self.values = self.make(size)
        return self.values[n]


@dataclass
class _Queue:
    """A fluid drop-tail FIFO in 1 ms steps (channel/queue.py's enqueue)."""

    rate_bps: float | None
    trace: tuple[int, ...] | None
    limit_bits: float
    backlog: float = 0.0
    step: int = 0                  # the 1 ms step the backlog is counted at

    def capacity(self, start: int, n: int) -> np.ndarray:
        """Bits per 1 ms step for steps [start, start + n)."""
        if self.trace is not None:
            period = int(self.trace[-1])
            ops = opportunities_per_step(self.trace, n, QUEUE_STEP_MS, start % period)
            return ops.astype(np.float64) * OPPORTUNITY_BYTES * 8
        return np.full(n, float(self.rate_bps) * QUEUE_STEP_MS / 1000.0)

    def offer(self, now_step: int, bits: float) -> tuple[bool, int]:
        """(accepted, ms of waiting) of a sample of ``bits`` arriving at step ``now_step``."""
        if now_step > self.step:          # drain the steps that passed with no arrival
            gone = self.capacity(self.step, now_step - self.step).sum()
            self.backlog = max(self.backlog - gone, 0.0)
            self.step = now_step
        need = self.backlog + bits
        window = 64
        while True:
            cap = self.capacity(self.step, window)
            if cap.sum() >= need or window >= 1 << 24:
                break
            window *= 4
        acc, extra, after = enqueue(np.array([[self.backlog]]), cap[None, None, :],
                                    np.array([[[bits]]]), np.array([[[True]]]),
                                    np.array([self.limit_bits]))
        if not acc[0, 0, 0]:
            return False, 0
        # enqueue reports the backlog after this step's capacity; keep it at the step start
        # and let the next arrival drain it, so a burst within one ms sees one queue.
        self.backlog = need
        return True, int(extra[0, 0, 0])


def _uses_queue(c: ChannelSettings, direction: str) -> bool:
    return c.rate_bps is not None or _trace(c, direction) is not None


def _trace(c: ChannelSettings, direction: str) -> tuple[int, ...] | None:
    return c.trace_up if direction == A_TO_B else c.trace_down


class Relay:
    """Decides every sample of the bridge (see the module doc).  Not thread-safe: the caller
    serialises calls (the bridge holds one lock around :meth:`decide`)."""

    def __init__(self, groups: Sequence[RuleGroup], seed: int,
                 matches: Callable[[str, str], bool], clock: Callable[[], float],
                 unmatched: str = "pass") -> None:
        if unmatched not in ("pass", "block"):
            raise RelayError(f"unmatched={unmatched!r}: use pass or block")
        self.groups = tuple(groups)
        self.seed = int(seed)
        self.matches = matches
        self.clock = clock
        self.unmatched = unmatched
        self.start = clock()
        self._counters: dict[tuple[str, str], int] = {}
        self._group_counters: dict[tuple[str, int, str], int] = {}
        self._chains: dict[tuple, _Chain] = {}
        self._queues: dict[tuple[str, int], _Queue] = {}
        self._match_cache: dict[str, tuple[int, ...]] = {}

    def groups_of(self, key: str) -> tuple[int, ...]:
        got = self._match_cache.get(key)
        if got is None:
            got = tuple(i for i, g in enumerate(self.groups) if self.matches(g.keyexpr, key))
            if len(self._match_cache) < 100_000:
                self._match_cache[key] = got
        return got

    def decide(self, direction: str, key: str, size: int) -> Decision:
        """The decision on the next sample of ``key`` in ``direction``, of ``size`` bytes."""
        if direction not in DIRECTIONS:
            raise RelayError(f"direction {direction!r}: use {A_TO_B} or {B_TO_A}")
        index = self._counters.get((direction, key), 0)
        self._counters[(direction, key)] = index + 1
        groups = self.groups_of(key)
        if not groups:
            reason = BLOCKED if self.unmatched == "block" else DELIVERED
            return Decision(direction, key, index, size, (), reason, 0.0)
        now_ms = (self.clock() - self.start) * 1000.0
        total, queued = 0.0, 0.0
        for gi in groups:
            ck = (direction, gi, key)
            n = self._group_counters.get(ck, 0)
            self._group_counters[ck] = n + 1
            base = self.groups[gi].channel
            c = base.at_step(int(math.floor(now_ms / base.step_ms + 1e-9)))
            link = link_id(direction, gi, key)
            if self._lost(c, link, n):
                return Decision(direction, key, index, size, groups, LOSS, 0.0)
            if _uses_queue(c, direction):
                ok, wait = self._queue(direction, gi, c).offer(
                    int(math.floor((now_ms + total) / QUEUE_STEP_MS)), size * 8.0)
                if not ok:
                    return Decision(direction, key, index, size, groups, QUEUE, 0.0)
                total += wait * QUEUE_STEP_MS
                queued += wait * QUEUE_STEP_MS
            total += self._delay_ms(c, link, n)
        return Decision(direction, key, index, size, groups, DELIVERED, total, queued)

    # --- the channel's rules, per sample ----------------------------------------------------

    def _chain(self, what: str, c: ChannelSettings, link: int,
               make: Callable[[int], np.ndarray]) -> _Chain:
        k = (what, c, link)
        ch = self._chains.get(k)
        if ch is None:
            ch = self._chains[k] = _Chain(make)
        return ch

    def _lost(self, c: ChannelSettings, link: int, n: int) -> bool:
        seed = np.uint64(self.seed)
        two = loss_model.two_state_params(c)
        if two is not None:
            pi_b, g2b, b2g, p_good, p_bad = two
            bad = self._chain("ge", c, link, lambda size: loss_model.two_state_chain(
                seed, np.uint64(link), size, pi_b, g2b, b2g)).at(n)
            p = p_bad if bad else p_good
        elif c.loss_state is not None:
            probs = np.asarray(c.loss_state, dtype=np.float64)
            state = self._chain("4s", c, link, lambda size: loss_model.four_state_chain(
                seed, np.uint64(link), size, probs)).at(n)
            p = 1.0 if state in (loss_model.BURST_LOST, loss_model.GAP_LOST) else 0.0
        else:
            p = c.loss
        if p <= 0.0:
            return False
        return bool(rules.loss_drops(seed, np.uint64(link), np.uint64(n), np.uint64(0), p))

    def _delay_ms(self, c: ChannelSettings, link: int, n: int) -> float:
        seed = np.uint64(self.seed)
        if c.reorder > 0 and uniform(seed, delay_model.P_REORDER, np.uint64(link),
                                     np.uint64(n), np.uint64(0)) < c.reorder:
            return 0.0
        if c.jitter_ms <= 0:
            return float(c.latency_ms)
        x = self._chain("jitter", c, link, lambda size: _jitter_x(c, self.seed, link, size)).at(n)
        return max(0.0, float(c.latency_ms + c.jitter_ms * x))

    def _queue(self, direction: str, gi: int, c: ChannelSettings) -> _Queue:
        q = self._queues.get((direction, gi))
        if q is None:
            limit = math.inf if c.queue_bytes is None else c.queue_bytes * 8.0
            q = self._queues[(direction, gi)] = _Queue(c.rate_bps, _trace(c, direction), limit)
        return q


def _jitter_x(c: ChannelSettings, seed: int, link: int, size: int) -> np.ndarray:
    """Standardised jitter draws X of samples 0..size-1 of one link (delay.jitter_steps's)."""
    sd, lk = np.uint64(seed), np.uint64(link)
    step = np.arange(size, dtype=np.uint64)[:, None]
    z = delay_model.ar1(delay_model.standard_normals(sd, delay_model.P_JITTER, lk, step,
                                                     np.uint64(0)), c.jitter_corr)
    mix = None
    if c.jitter_dist == "paretonormal":
        mix = delay_model.ar1(delay_model.standard_normals(
            sd, delay_model.P_JITTER ^ delay_model.P_JITTER_MIX, lk, step, np.uint64(0)),
            c.jitter_corr)
    return delay_model.standardised(c.jitter_dist, z, mix)[:, 0]


def decisions_for(groups: Sequence[RuleGroup], seed: int, matches: Callable[[str, str], bool],
                  direction: str, key: str, sizes: Sequence[int], unmatched: str = "pass",
                  clock: Callable[[], float] | None = None) -> list[Decision]:
    """The decisions on a stream of samples of one key, recomputed from the rule alone (what a
    test compares a bridge's deliveries with)."""
    relay = Relay(groups, seed, matches, clock or (lambda: 0.0), unmatched)
    return [relay.decide(direction, key, s) for s in sizes]
