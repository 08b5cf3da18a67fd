"""The realtime clock (``--clock realtime --step-ms 40``) as pure schedules over injected timers.

The channel rules are not here: :class:`RealtimeChannel` asks the episode's
:class:`~agentcomm.channel.Channel` for every decision (``transmit``: loss, Gilbert-Elliott,
bandwidth, budget, delays; ``release``: D5 and D6 when a copy reaches its receiver;
``stale_repeats``), exactly as lockstep does, and only decides *when* things happen:

* each surviving copy is held on a timer for ``latency_ms`` (D1, in milliseconds, not rounded
  to steps) plus its D4 extra delay in steps times ``step_ms``, from the time the last copy
  of its step was put (netem holds a packet from when it entered the link; so no copy is
  released early, and a step's copies go out together: :func:`release_time`), within the
  window that keeps the step it lands in;
* a released copy counts in the step whose action will use it: the step the proxy is at if
  the receivers' deadline of that step (``DEADLINE`` of a period after the step began) has
  not passed, else the next one (a timer that fires late counts later, as it should);
* at every step the proxy hands each receiver its remembered copies again (D5), except on
  links that a copy planned for this step refreshes (its hold says which step it lands in);
  a copy that is late then leaves its receiver without that sender's copy for the step;
* :class:`RealtimeReceiver`: an agent acts at its deadline (``DEADLINE`` of the step period
  after its observation) with what has arrived since its previous action: per sender, the
  copy with the newest stamp (then the lowest copy index, as the channel orders copies).

Timers come from a :class:`~agentcomm.protocol.clock.Timers`: asyncio's loop in the processes
(agentcomm.roles.realtime), a :class:`~agentcomm.protocol.clock.VirtualClock` in the tests,
where realtime and lockstep give identical deliveries (tests/test_protocol_realtime.py).
Receivers are not told which copies are stale repeats in this mode (the stock methods do not
use that flag).

Timing fidelity (issue 11, agentcomm.protocol.fidelity): both sides keep a step clock; the
proxy's releases and finish and the agents' deadlines are set against it (``call_at``), never
chained, and each measures its own lateness: the proxy counts late copies (released after the
deadline of the step they land in, or after the episode ended) and its queue depth, an agent
its late actions and the copies that reached it in another step than the one they land in
(computed from the channel's delay draws of the seed).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agentcomm.channel import Channel, Transmission
from agentcomm.channel.core import Delivery, Handed
from agentcomm.channel.queue import uses_queue
from agentcomm.core import Inbox, PolicyInput, Topology
from agentcomm.protocol.clock import TimerHandle, Timers
from agentcomm.protocol.fidelity import (
    DEADLINE,
    LatenessMeter,
    StepClock,
    copy_late,
    due_step,
    slack_ms,
)
from agentcomm.protocol.lockstep import EpisodeSpec, ProtocolError, ProxyEpisode
from agentcomm.tasks.policy import MessageAges
from agentcomm.wire import Header, RejectKind, serial_newer

#: ``send(receiver, message)``: hand a wire message to a receiver (``rx/<receiver>``).
Send = Callable[[int, bytes], None]


class RealtimeChannel:
    """The channel of one episode under the realtime clock, on ``timers``.

    ``send`` hands a DATA message to a receiver; ``on_transmit(t, tx, topology)`` sees each
    step's decisions (the recorder); ``on_finish()`` is called once the last held copy is out;
    ``on_deliver(t, delivery, topology)`` sees each release as a one-link delivery (the
    recorder's counts); ``queue_depth()`` is the messages waiting in the process (fidelity).
    """

    def __init__(self, spec: EpisodeSpec, timers: Timers, send: Send,
                 on_transmit: Callable[[int, Transmission, Topology], None],
                 on_finish: Callable[[], None],
                 on_deliver: Callable[[int, Delivery, Topology], None] | None = None,
                 queue_depth: Callable[[], int] | None = None,
                 sent_at: Callable[[], float | None] | None = None,
                 flush: Callable[[], None] | None = None) -> None:
        self.base = ProxyEpisode(spec)   # copy collection, the channel, the load
        self.spec, self.timers, self.send = spec, timers, send
        self.on_transmit, self.on_finish = on_transmit, on_finish
        self.on_deliver, self.queue_depth = on_deliver, queue_depth
        # ``sent_at()``: when the copy being handed to :meth:`on_data` was put by its sender,
        # on ``timers``' clock (None: not known, its arrival is taken); ``flush()``: put out
        # what ``send`` was given (called once a group of releases is sent, so that they
        # do not wait for the next turn of the event loop).
        self.sent_at, self.flush = sent_at, flush
        # When the step's last copy was put (the copies of a step are released together:
        # every copy of a step waits for the step anyway, the channel decides it whole).
        self.latest_put: dict[int, float] = {}  # wire stamp -> the step's latest put
        self.last_due = float("-inf")       # the latest release planned
        self.topo, self.n_steps, self.receivers = self.base.topo, self.base.n_steps, \
            self.base.receivers
        self.channel = self.base.channel
        s = spec.channel_settings
        self.step_s = spec.step_ms / 1000.0
        self.latency_s = s.latency_ms / 1000.0
        self.latency_steps = s.latency_steps
        self.t_now = -1                     # the last step transmitted
        self.t_now_at = 0.0                 # when it was transmitted
        self.landing: dict[int, set[int]] = {}  # step -> links a held copy is planned for
        # Timer handles (a list: asyncio's handles hash by their time, and a step's copies
        # share one, so a set of them cost a comparison with every other copy of the step).
        self.timers_set: list[TimerHandle] = []
        # Releases due at one time share one timer, in the order they were planned (as one
        # timer each would fire them: the virtual clock is first in, first out at equal
        # times); due time -> the releases' arguments.
        self.due: dict[float, list[tuple]] = {}
        self.finished = False
        self.holds: list[float] = []        # every hold, in s (benchmarks read them)
        self.clock = StepClock(self.step_s)  # releases against the step clock (fidelity)
        self.meter = LatenessMeter()          # lateness of releases
        self.late_copies = 0
        self.max_queue = 0

    @property
    def done(self) -> bool:
        return self.finished

    @property
    def t(self) -> int:
        return self.base.t

    def load(self) -> dict[str, Any]:
        """The episode's load, with the proxy's timing (``fidelity``, protocol/fidelity.py)."""
        return {**self.base.load(), "fidelity": {
            "late_copies": self.late_copies, "max_lateness_ms": self.meter.max_lateness_ms,
            "max_queue": self.max_queue}}

    def hold(self, send_step: int, arrival: int) -> float:
        """Seconds a copy sent at ``send_step`` and due at step ``arrival`` is held."""
        return self.latency_s + (arrival - send_step - self.latency_steps) * self.step_s

    def landing_step(self, send_step: int, hold: float) -> int:
        """The step whose action uses a copy sent at ``send_step`` and held ``hold`` s, when
        its timer is on time: the first whose deadline comes after its release."""
        return due_step(send_step, hold, self.step_s)

    def step_now(self) -> int:
        """The step whose action will use a copy released now (see the module docstring)."""
        past_deadline = self.timers.now() - self.t_now_at >= DEADLINE * self.step_s - 1e-9
        return self.t_now + 1 if past_deadline else self.t_now

    def on_data(self, header: Header, values: np.ndarray) -> None:
        self.base.on_data(header, values)
        now = self.timers.now()
        sent = self.sent_at() if self.sent_at is not None else None
        put = now if sent is None else min(sent, now)
        if put > self.latest_put.get(header.stamp, float("-inf")):
            self.latest_put[header.stamp] = put

    def on_end(self, sender: int, t: int) -> None:
        if self.base.end_of_step(sender, t):
            self._transmit()

    def _transmit(self) -> None:
        t, tx, values = self.base.transmit_step()
        self.on_transmit(t, tx, self.topo)
        self.t_now, self.t_now_at = t, self.timers.now()
        start = self.clock.observe(t, self.t_now_at)
        if self.queue_depth is not None:
            self.max_queue = max(self.max_queue, self.queue_depth())
        # Every instance the network carries: the copy, and its duplicate where the channel
        # made one (channel/delay.py: its own loss and delay).
        # Held from the step's last put, not each copy's own: never early for any copy of
        # the step, and one release (one frame per receiver) per due time.  Per-copy holds
        # made one timer and one put per copy, and at 16 CP agents that cost the agents and
        # the proxy more than the step had (measured: issue 11 in docs/decisions.md).
        sent = self.latest_put.pop(t % 65536, start)
        for arrival in (a[:, t] for a in self._arrivals()):
            for li, c in np.argwhere(arrival >= 0):
                li, c = int(li), int(c)
                v = values.get((li, c))
                if v is None:
                    continue
                hold = self.hold(t, int(arrival[li, c]))
                lands = self.landing_step(t, hold)
                self.landing.setdefault(lands, set()).add(li)
                due = release_time(sent, start, hold, lands - t, self.step_s)
                self._plan(due, (li, t, c, v, due, lands))
                self.holds.append(hold)
        for h in self.channel.stale_repeats(0, t, self.landing.pop(t, set())):
            self._send(h.link, h.send_step, h.copy, h.content)
        if t + 1 >= self.n_steps:
            # The longest hold ends the episode (duplicates included).
            holds = [self.hold(s, int(a)) for arrivals in self._arrivals()
                     for s in range(self.n_steps) for a in arrivals[:, s].reshape(-1) if a >= 0]
            longest = max(holds, default=0.0)
            end = max(start + longest, self.last_due) + 0.01
            self.timers_set.append(self.timers.call_at(end, self._finish))

    def _arrivals(self) -> list[np.ndarray]:
        """(L, T, C) delivery steps of every instance: copies, and duplicates if any."""
        ch = self.channel
        return [ch.arrival[0]] + ([ch.dup_arrival[0]] if ch.dup_arrival is not None else [])

    def _plan(self, when: float, release: tuple) -> None:
        """Release a copy at ``when`` (``release``: :meth:`_release`'s arguments)."""
        group = self.due.get(when)
        self.last_due = max(self.last_due, when)
        if group is None:
            self.due[when] = group = []
            self.timers_set.append(self.timers.call_at(when, self._release_due, when))
        group.append(release)

    def _release_due(self, when: float) -> None:
        for release in self.due.pop(when, ()):
            self._release(*release)
        if self.flush is not None:
            self.flush()

    def _release(self, li: int, send_step: int, c: int, values: np.ndarray, due: float,
                 lands: int) -> None:
        if self.finished:
            self.late_copies += 1  # due before the episode's end, released after it
            return
        at = self.timers.now()
        self.meter.event(due, at)
        self.late_copies += copy_late(at, self.clock, lands)
        now = self.step_now()
        handed = self.channel.release(0, li, now, send_step, c, values)
        if self.on_deliver is not None:
            self.on_deliver(now, one_link_delivery(self.topo.n_links, self.channel.dim, li,
                                                   handed), self.topo)
        if handed is not None:
            self._send(li, send_step, c, handed.content)

    def _send(self, li: int, send_step: int, c: int, content: np.ndarray) -> None:
        self.send(int(self.topo.links[li][1]), self.base.data_message(li, send_step, c, content))

    def _finish(self) -> None:
        if not self.finished:
            self.finished = True
            self.on_finish()

    def close(self) -> None:
        self.finished = True
        for h in self.timers_set:
            h.cancel()


def release_time(sent: float, start: float, hold: float, ahead: int, step_s: float) -> float:
    """When to release a copy put by its sender at ``sent``, held ``hold`` s, of the step
    whose nominal start (the proxy's step clock) is ``start`` and landing ``ahead`` steps
    later (:func:`~agentcomm.protocol.fidelity.due_step` of ``hold``).

    Netem holds a packet from when it entered the link and never delivers it early: the
    copy is released at ``sent + hold``.  The step it lands in is fixed by ``hold`` alone
    (the schedule's conformance with lockstep), so the release stays within that step's
    window: after the previous step's deadline and before its own, each with a guard of
    half the slack (the receivers' deadlines are on their own clocks, a transport hop
    earlier than the proxy's, and the copy must still reach them).  Where the step's
    nominal release ``start + hold`` is itself nearer a deadline than the guard, the window
    reaches it.  Only a copy put so late that ``sent + hold`` falls after the window (its
    sender was more than the guard late) is released before that, at the window's end."""
    nominal = start + hold
    guard = slack_ms(step_s * 1000.0) / 2000.0
    deadline = start + (ahead + DEADLINE) * step_s
    hi = max(nominal, deadline - guard)
    lo = min(nominal, deadline - step_s + guard) if ahead > 0 else float("-inf")
    return min(max(sent + hold, lo), hi)


def one_link_delivery(n_links: int, dim: int, li: int, handed: Handed | None) -> Delivery:
    """The recorder's view of one release (a :class:`Delivery` of link ``li`` alone): the copy
    handed, or (``handed`` None) discarded (stale memory, or superseded); so that
    ``agentcomm info`` counts realtime deliveries, corruptions and discards as in lockstep."""
    one = np.zeros((1, n_links), bool)
    ints = np.zeros((1, n_links), np.int64)
    content = np.zeros((1, n_links, dim), np.float32)

    def at(v: int, base: int = 0) -> np.ndarray:
        a = np.full((1, n_links), base, np.int64)
        a[0, li] = v
        return a

    if handed is None:
        return Delivery(present=one, send_step=at(-1, -1), copy=ints, stale=one, kept=ints,
                        arrived=at(1), discarded=at(1), content=content)
    present = one.copy()
    present[0, li] = True
    content[0, li, :handed.kept] = handed.content
    return Delivery(present=present, send_step=at(handed.send_step, -1), copy=at(handed.copy),
                    stale=one, kept=at(handed.kept), arrived=at(1), discarded=ints,
                    content=content)


class RealtimeReceiver:
    """An agent under the realtime clock: acts at its deadline with what has arrived."""

    def __init__(self, spec: EpisodeSpec, agent: int, timers: Timers,
                 publish: Callable[[int, int, np.ndarray, dict[str, int]], None]) -> None:
        self.spec, self.agent, self.timers, self.publish = spec, agent, timers, publish
        self.decisions: Any = None  # issue 12: an AgentDecisions, set by the node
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
        self.timers_set: list[TimerHandle] = []
        self.step_s = spec.step_ms / 1000.0
        self.clock = StepClock(self.step_s)  # deadlines against the step clock (fidelity)
        self.meter = LatenessMeter(slack_ms(spec.step_ms))
        self.mistimed = 0
        # Each copy's landing step, from the channel's delay draws (the seed's, as the
        # proxy's): a copy that reaches this agent for another step was mistimed by the host.
        # Not checked where the delay is not the draws' alone: stale memory republishes old
        # copies, duplicates have their own delay, a queue adds its backlog.
        s = spec.channel_settings
        self.delay: np.ndarray | None = None
        if s.stale_steps == 0 and s.duplicate == 0 and not uses_queue(s):
            ch = Channel([s], self.seeds, topo, task.n_steps, self.method.copies, task.dim)
            self.delay = ch.delay[0]
            self.latency_s, self.latency_steps = s.latency_ms / 1000.0, s.latency_steps
            self.link_of = {int(topo.links[li][0]): int(li) for li in self.slots if li >= 0}

    @property
    def done(self) -> bool:
        return self.t >= self.task.n_steps

    def on_obs(self, t: int, obs: np.ndarray) -> None:
        due = self.clock.observe(t, self.timers.now()) + self.step_s * DEADLINE
        self.timers_set.append(self.timers.call_at(due, self._act, t, obs, due))
        return None

    def on_data(self, header: Header, values: np.ndarray) -> None:
        j = self.slot_of.get(header.sender)
        if j is None:
            raise ProtocolError(f"agent {self.agent}: DATA from {header.sender}",
                                RejectKind.SPOOFED_SENDER)
        if self.delay is not None and header.stamp < self.delay.shape[1] \
                and header.copy < self.delay.shape[2]:
            extra = int(self.delay[self.link_of[header.sender], header.stamp, header.copy])
            hold = self.latency_s + (extra - self.latency_steps) * self.step_s
            self.mistimed += due_step(header.stamp, hold, self.step_s) != self.t
        old = self.newest.get(j)
        # The newest stamp, then the lowest copy index (the channel's own order, SPEC §3).
        if old is None or serial_newer(header.stamp, old[0].stamp) or (
                header.stamp == old[0].stamp and header.copy < old[0].copy):
            self.newest[j] = (header, values)

    def on_end(self, t: int, body: dict) -> None:
        return None  # no step barrier in realtime

    def inbox(self) -> Inbox:
        """What has arrived since the previous action, per inbox slot (and forget it)."""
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
        return Inbox(present, stamp, np.zeros_like(present), n, content)

    def _act(self, t: int, obs: np.ndarray, due: float) -> None:
        late = self.meter.event(due, self.timers.now())
        inbox = self.inbox()
        received = self.method.decode(self.state, inbox, t)
        if self.decisions is not None:  # issue 12: a recorder wants what it decoded
            self.decisions.decoded(t, obs, received)
        age = self.ages.update(inbox, t) if self.ages is not None else None
        x = PolicyInput(obs[None, None], received, self.seeds, self.agents, t, age)
        action = self.policy.act(self.task, x)
        self.t = t + 1
        timing = {"late": 1} if late else {}
        if self.mistimed:
            timing["mistimed"], self.mistimed = self.mistimed, 0
        self.publish(self.spec.episode, t, action[0, 0], timing)

    def close(self) -> None:
        for h in self.timers_set:
            h.cancel()


__all__ = ["DEADLINE", "RealtimeChannel", "RealtimeReceiver", "one_link_delivery",
           "release_time"]
