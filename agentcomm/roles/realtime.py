"""The realtime clock in the role processes: the schedules of agentcomm.protocol.realtime on
asyncio's timers.  No rule and no schedule lives here (see that module for both, and
agentcomm.protocol.fidelity for the timing monitor)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from agentcomm.protocol.hooks import NullObserver
from agentcomm.protocol.lockstep import EpisodeSpec
from agentcomm.protocol.realtime import DEADLINE, RealtimeChannel, RealtimeReceiver


class LoopTimers:
    """asyncio's loop as a :class:`~agentcomm.protocol.clock.Timers` (``loop.time()``)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    def now(self) -> float:
        return self.loop.time()

    def call_later(self, delay: float, fn: Callable[..., Any], *args: Any) -> asyncio.TimerHandle:
        return self.loop.call_later(delay, fn, *args)

    def call_at(self, when: float, fn: Callable[..., Any], *args: Any) -> asyncio.TimerHandle:
        return self.loop.call_at(when, fn, *args)


#: How long before a release is due the proxy's timer wakes, to wait out the rest on the
#: clock: a thread blocked in ``select()`` wakes 0.05-0.3 ms after its timeout on this VM, and
#: that lateness was added to every copy's delay (issue 11, deliverable 2).
SPIN_S = 0.0003


class SpinTimers(LoopTimers):
    """:class:`LoopTimers` whose timers fire when due, not when the kernel wakes the loop:
    each wakes :data:`SPIN_S` early and spins on the loop's clock until its time (at most
    that long, once per group of releases; a timer already due runs at once)."""

    def call_at(self, when: float, fn: Callable[..., Any], *args: Any) -> asyncio.TimerHandle:
        return self.loop.call_at(when - SPIN_S, self._on_time, when, fn, args)

    def _on_time(self, when: float, fn: Callable[..., Any], args: tuple) -> None:
        while self.loop.time() < when:
            pass
        fn(*args)


def proxy_episode(spec: EpisodeSpec, proxy: Any) -> RealtimeChannel:
    """The realtime channel of one episode inside the proxy process: copies out on
    ``rx/<receiver>`` (and to the recorder, with each release as a one-link delivery), the
    load (with the proxy's timing) on ``ctl/load`` once it is over."""
    def send(receiver: int, msg: bytes) -> None:
        key = proxy.keys.rx(receiver)
        proxy.rt.put(key, msg)
        proxy.observer.on_raw(key, msg)
        proxy.copies_out += 1

    def on_transmit(t, tx, topo) -> None:
        proxy.observer.on_transmit(spec.episode, t, tx, topo)

    def on_deliver(t, d, topo) -> None:
        proxy.observer.on_deliver(spec.episode, t, d, topo)

    episode: RealtimeChannel | None = None

    def on_finish() -> None:
        proxy.finish(spec.episode, episode)

    # Nothing to build per release when nothing records deliveries (``--no-record``).
    counts = getattr(type(proxy.observer), "on_deliver", None) is not NullObserver.on_deliver
    # Copies are held from when their senders put them (the samples' timestamps,
    # transport/bridge.py), and a group of releases goes out at once, not a loop turn later.
    episode = RealtimeChannel(spec, SpinTimers(proxy.rt.loop), send, on_transmit, on_finish,
                              on_deliver if counts else None, proxy.rt.queue_depth,
                              proxy.rt.sent_at, proxy.rt.flush)
    return episode


def receiver(spec: EpisodeSpec, agent: int, loop: asyncio.AbstractEventLoop,
             publish: Callable[..., None]) -> RealtimeReceiver:
    return RealtimeReceiver(spec, agent, LoopTimers(loop), publish)


__all__ = ["DEADLINE", "LoopTimers", "proxy_episode", "receiver"]
