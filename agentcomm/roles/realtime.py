"""The realtime clock (``--clock realtime --step-ms 40``): wall-clock steps, real timers.

* The environment ticks every ``step_ms`` of wall-clock time (environment.py).
* Senders encode and send as soon as their observation arrives (as in lockstep).
* The proxy decides every copy with the same channel rules and draws as in lockstep
  (``Channel.transmit``: loss, Gilbert-Elliott, bandwidth, budget, delay draws), but holds each
  surviving copy on a real timer: ``latency_ms`` (D1, in milliseconds, not rounded to steps)
  plus the copy's D4 extra delay in steps times ``step_ms``.  On release it applies D6 with the
  same draws, and D5 on the receiver's current step: between refreshes a released copy is
  discarded and, at every step tick, the receiver is handed its remembered copy again.
* An agent acts at its deadline (``DEADLINE`` of the step period after its observation) with
  whatever has arrived since its previous action: per sender, the copy with the newest stamp.

Results are statistical: a copy that arrives just after a deadline counts one step later.
Receivers are not told which copies are stale repeats in this mode (the stock methods do not
use that flag).
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from agentcomm.channel import Channel, rules
from agentcomm.channel.core import Delivery
from agentcomm.core import Inbox, PolicyInput
from agentcomm.protocol.fidelity import (
    DEADLINE,
    LatenessMeter,
    StepClock,
    copy_late,
    due_step,
    slack_ms,
)
from agentcomm.protocol.lockstep import ENCODING_OF_BITS, EpisodeSpec, ProtocolError
from agentcomm.tasks.policy import MessageAges
from agentcomm.wire import Header, encode_data, serial_newer

_U16 = 1 << 16


class RealtimeReceiver:
    """An agent under the realtime clock: acts at its deadline with what has arrived."""

    def __init__(self, spec: EpisodeSpec, agent: int, rt: Any, publish) -> None:
        self.spec, self.agent, self.rt, self.publish = spec, agent, rt, publish
        self.task = task = spec.task_obj()
        self.method = spec.method_obj()
        self.policy = spec.policy_obj()
        topo = task.topology
        self.slots = topo.inbox_links[agent]
        self.slot_of = {int(topo.links[li][0]): k for k, li in enumerate(self.slots) if li >= 0}
        self.k = len(self.slots)
        self.state = self.method.init_state(1, 1, self.k, task.dim)
        self.ages = MessageAges(1, 1, self.k) if self.policy.uses_age else None
        self.seeds = np.array([spec.seed], dtype=np.int64)
        self.agents = np.array([agent], dtype=np.int64)
        self.newest: dict[int, tuple[Header, np.ndarray]] = {}
        self.t = 0
        self.timers: list[asyncio.TimerHandle] = []
        self.step_s = spec.step_ms / 1000.0
        self.clock = StepClock(self.step_s)  # deadlines against the step clock (fidelity)
        self.meter = LatenessMeter(slack_ms(spec.step_ms))
        # Each copy's due step, from the channel's delay draws (the seed's, as the proxy's):
        # a copy that reaches this agent for another step than its due one was mistimed by
        # the host.  Stale memory republishes old copies by design: not checked there.
        s = spec.channel_settings
        self.mistimed = 0
        self.delay = None
        if s.stale_steps == 0:
            ch = Channel([s], self.seeds, topo, task.n_steps, self.method.copies, task.dim)
            self.delay = ch.delay[0]
            self.latency_s, self.latency_steps = s.latency_ms / 1000.0, s.latency_steps
            self.link_of = {int(topo.links[li][0]): int(li) for li in self.slots if li >= 0}

    @property
    def done(self) -> bool:
        return self.t >= self.task.n_steps

    def on_obs(self, t: int, obs: np.ndarray) -> None:
        loop = asyncio.get_running_loop()
        due = self.clock.observe(t, loop.time()) + self.step_s * DEADLINE
        self.timers.append(loop.call_at(due, self._act, t, obs, due))
        return None

    def on_data(self, header: Header, values: np.ndarray) -> None:
        j = self.slot_of.get(header.sender)
        if j is None:
            raise ProtocolError(f"agent {self.agent}: DATA from {header.sender}")
        if self.delay is not None and header.stamp < self.delay.shape[1] \
                and header.copy < self.delay.shape[2]:
            extra = int(self.delay[self.link_of[header.sender], header.stamp, header.copy])
            hold = self.latency_s + (extra - self.latency_steps) * self.step_s
            self.mistimed += due_step(header.stamp, hold, self.step_s) != self.t
        old = self.newest.get(j)
        if old is None or serial_newer(header.stamp, old[0].stamp):
            self.newest[j] = (header, values)

    def on_end(self, t: int, body: dict) -> None:
        return None  # no step barrier in realtime

    def _act(self, t: int, obs: np.ndarray, due: float) -> None:
        late = self.meter.event(due, asyncio.get_running_loop().time())
        k, d = self.k, self.task.dim
        present = np.zeros((1, 1, k), bool)
        stamp = np.zeros((1, 1, k), np.int64)
        n = np.zeros((1, 1, k), np.int64)
        content = np.zeros((1, 1, k, d), np.float32)
        for j, (h, v) in self.newest.items():
            present[0, 0, j] = True
            stamp[0, 0, j] = h.stamp
            n[0, 0, j] = len(v)
            content[0, 0, j, : len(v)] = v
        self.newest = {}
        inbox = Inbox(present, stamp, np.zeros_like(present), n, content)
        received = self.method.decode(self.state, inbox, t)
        age = self.ages.update(inbox, t) if self.ages is not None else None
        x = PolicyInput(obs[None, None], received, self.seeds, self.agents, t, age)
        action = self.policy.act(self.task, x)
        self.t = t + 1
        timing = {"late": 1} if late else {}
        if self.mistimed:
            timing["mistimed"], self.mistimed = self.mistimed, 0
        self.publish(self.spec.episode, t, action[0, 0], timing)

    def close(self) -> None:
        for h in self.timers:
            h.cancel()


class RealtimeProxyEpisode:
    """The channel of one episode under the realtime clock (see the module docstring)."""

    def __init__(self, spec: EpisodeSpec, proxy: Any) -> None:
        from agentcomm.protocol.lockstep import ProxyEpisode

        self.base = base = ProxyEpisode(spec)   # channel, topology, load, outgoing()
        self.spec, self.proxy = spec, proxy
        self.topo, self.n_steps, self.receivers = base.topo, base.n_steps, base.receivers
        self.channel = ch = base.channel
        self.settings = s = spec.channel_settings
        self.step_ms = spec.step_ms
        self.latency_s = s.latency_ms / 1000.0
        self.latency_steps = s.latency_steps
        self.timers: set[asyncio.TimerHandle] = set()
        self.t_now = -1
        self.period = int(ch.params.stale_period[0])
        self.phase = ch.phase[0]
        self.memory: dict[int, bytes] = {}   # link -> remembered wire message (D5)
        self.rx_seq = np.zeros(self.topo.n_links, dtype=np.int64)
        self.finished = False
        self.holds: list[float] = []
        self.clock = StepClock(self.step_ms / 1000.0)  # releases against the step clock
        self.meter = LatenessMeter()                    # lateness of releases (fidelity.py)
        self.late_copies = 0
        self.max_queue = 0

    @property
    def done(self) -> bool:
        return self.finished

    def load(self) -> dict[str, Any]:
        return {**self.base.load(), "fidelity": {
            "late_copies": self.late_copies, "max_lateness_ms": self.meter.max_lateness_ms,
            "max_queue": self.max_queue}}

    def on_data(self, header: Header, values: np.ndarray) -> None:
        self.base.on_data(header, values)

    def on_end(self, sender: int, t: int):
        b = self.base
        if t != b.t:
            raise ProtocolError(f"END_OF_STEP of node {sender} for step {t}, proxy at {b.t}")
        b.ended.add(sender)
        if len(b.ended) < len(b.senders):
            return None
        self._transmit(t)
        return None

    def _transmit(self, t: int) -> None:
        b, ch = self.base, self.channel
        out = b.outgoing()
        tx = ch.transmit(t, out)
        self.proxy.observer.on_transmit(self.spec.episode, t, tx, self.topo)  # the recorder
        b.bits[:, t, :] = tx.bits[0]
        b.sent_slots += int(out.sent.any(axis=-1).sum()) if out.sent.size else 0
        values = {}
        for datas in b.pending.values():
            for h, v in datas:
                values[(b.link_of[(h.sender, h.receiver)], h.copy)] = v
        for s in b.senders:
            b.pending[s] = []
        b.ended = set()
        b.t += 1
        self.t_now = t
        loop = asyncio.get_running_loop()
        start = self.clock.observe(t, loop.time())
        self.max_queue = max(self.max_queue, self.proxy.rt.queue_depth())
        # D5: at a non-refresh step each receiver is handed its remembered copy again.
        if self.period > 1:
            for li, msg in self.memory.items():
                if not rules.is_refresh(t, self.phase[li], self.period):
                    self._publish(li, msg)
        ok = np.argwhere(tx.reason[0] == rules.IN_FLIGHT)
        for li, c in ok:
            extra = int(tx.arrival[0, li, c]) - t - self.latency_steps
            hold = self.latency_s + extra * self.step_ms / 1000.0
            v = values.get((int(li), int(c)))
            if v is None:
                continue
            h = loop.call_at(start + hold, self._release, int(li), t, int(c),
                             int(tx.kept[0, li, c]), int(tx.bits[0, li, c]), v, start + hold,
                             due_step(t, hold, self.step_ms / 1000.0))
            self.timers.add(h)
            self.holds.append(hold)
        if t + 1 >= self.n_steps:
            # The episode ends once the last held copy is out.
            longest = max((self.latency_s + (int(a) - s - self.latency_steps)
                           * self.step_ms / 1000.0
                           for s in range(self.n_steps)
                           for a in ch.arrival[0, :, s].reshape(-1) if a >= 0), default=0.0)
            loop.call_at(start + longest + 0.01, self._finish)

    def _release(self, li: int, send_step: int, c: int, kept: int, bits: int,
                 values: np.ndarray, due: float, step_due: int) -> None:
        if self.finished:
            self.late_copies += 1  # due before the episode's end, released after it
            return
        at = asyncio.get_running_loop().time()
        self.meter.event(due, at)
        self.late_copies += copy_late(at, self.clock, step_due)
        ch = self.channel
        now = max(self.t_now, send_step)
        if self.period > 1 and not rules.is_refresh(now, self.phase[li], self.period):
            self._observe(li, now, send_step, c, kept, None)
            return  # stale memory: arrivals between refreshes are discarded
        content = np.zeros((1, self.topo.n_links, ch.dim), np.float32)
        content[0, li, :kept] = values[:kept]
        if ch.conflict_on:
            present = np.zeros((1, self.topo.n_links), bool)
            present[0, li] = True
            keptv = np.zeros((1, self.topo.n_links), np.int64)
            keptv[0, li] = kept
            step = np.full((1, self.topo.n_links), send_step, np.int64)
            copy = np.full((1, self.topo.n_links), c, np.int64)
            content = ch._conflict(content, present, keptv, step, copy)
        s, r, _ = self.topo.links[li]
        msg = encode_data(sender=s, receiver=r, stamp=send_step % _U16,
                          seq=int(self.rx_seq[li]) % _U16, copy=c, episode=self.spec.episode,
                          values=content[0, li, :kept], encoding=ENCODING_OF_BITS[bits])
        self.rx_seq[li] += 1
        if self.period > 1:
            self.memory[li] = msg
        self._observe(li, now, send_step, c, kept, content)
        self._publish(li, msg)

    def _observe(self, li: int, step: int, send_step: int, c: int, kept: int,
                 content: np.ndarray | None) -> None:
        """The recorder's view of one release (``on_deliver`` with this link alone): handed,
        or (``content`` None) discarded by stale memory; so that ``agentcomm info`` counts
        realtime deliveries, corruptions and discards as it does in lockstep."""
        n = self.topo.n_links
        one = np.zeros((1, n), bool)
        one[0, li] = True
        ints = np.zeros((1, n), np.int64)
        handed = content is not None

        def at(v: int) -> np.ndarray:
            a = ints.copy()
            a[0, li] = v
            return a

        d = Delivery(present=one if handed else ~np.ones_like(one),
                     send_step=at(send_step if handed else -1), copy=at(c if handed else 0),
                     stale=np.zeros_like(one), kept=at(kept if handed else 0), arrived=at(1),
                     discarded=at(0 if handed else 1),
                     content=content if handed else np.zeros((1, n, self.channel.dim),
                                                             np.float32))
        self.proxy.observer.on_deliver(self.spec.episode, step, d, self.topo)

    def _publish(self, li: int, msg: bytes) -> None:
        r = self.topo.links[li][1]
        key = self.proxy.keys.rx(r)
        self.proxy.rt.put(key, msg)
        self.proxy.observer.on_raw(key, msg)
        self.proxy.copies_out += 1

    def _finish(self) -> None:
        if not self.finished:
            self.finished = True
            self.proxy.finish(self.spec.episode, self)

    def close(self) -> None:
        self.finished = True
        for h in self.timers:
            h.cancel()


__all__ = ["DEADLINE", "RealtimeProxyEpisode", "RealtimeReceiver"]
