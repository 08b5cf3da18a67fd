"""Clocks for the protocol's timed logic: the wall clock for processes, a virtual one for tests.

The realtime schedule, the supervisor's judgement of a run and the timeout logic read time only
through a :class:`Clock` (``now()``) and set deadlines only through a :class:`Timers`
(``call_later``), so the same code runs on asyncio's loop in a role process
(agentcomm.roles.timers) and on a :class:`VirtualClock` in a test, which jumps from deadline
to deadline without sleeping (Trio's ``MockClock(autojump_threshold=0)`` is the model).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from typing import Any, Protocol


class Clock(Protocol):
    """Seconds on a monotonic clock (the origin is arbitrary)."""

    def now(self) -> float: ...


class TimerHandle(Protocol):
    def cancel(self) -> None: ...


class Timers(Clock, Protocol):
    """A clock that can also call ``fn(*args)`` once ``delay`` seconds from now, or at a time."""

    def call_later(self, delay: float, fn: Callable[..., Any], *args: Any) -> TimerHandle: ...

    def call_at(self, when: float, fn: Callable[..., Any], *args: Any) -> TimerHandle:
        """Call ``fn(*args)`` at time ``when`` of :meth:`now` (schedules against a step
        clock, not chained delays: issue 11)."""
        ...


class WallClock:
    """``time.monotonic``: what role processes use."""

    def now(self) -> float:
        return time.monotonic()


class _VirtualHandle:
    __slots__ = ("when", "order", "fn", "args", "cancelled")

    def __init__(self, when: float, order: int, fn: Callable[..., Any], args: tuple) -> None:
        self.when, self.order, self.fn, self.args = when, order, fn, args
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True

    def __lt__(self, other: _VirtualHandle) -> bool:
        return (self.when, self.order) < (other.when, other.order)


class VirtualClock:
    """Virtual time: ``now()`` moves only when told to, and timers fire in deadline order
    (ties in the order they were set, as asyncio does).

    * :meth:`advance` moves time forward by ``dt``, firing every timer due on the way, each
      with ``now()`` equal to its own deadline;
    * :meth:`run` is the autojump: it jumps to the next deadline and fires it, until no timer
      is left (or ``until`` is reached), so a test of a 40 ms schedule takes no wall time.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._heap: list[_VirtualHandle] = []
        self._order = itertools.count()

    def now(self) -> float:
        return self._now

    def call_later(self, delay: float, fn: Callable[..., Any], *args: Any) -> _VirtualHandle:
        h = _VirtualHandle(self._now + max(0.0, float(delay)), next(self._order), fn, args)
        heapq.heappush(self._heap, h)
        return h

    def call_at(self, when: float, fn: Callable[..., Any], *args: Any) -> _VirtualHandle:
        return self.call_later(when - self._now, fn, *args)

    def next_deadline(self) -> float | None:
        """The deadline of the next live timer (None if there is none)."""
        while self._heap and self._heap[0].cancelled:
            heapq.heappop(self._heap)
        return self._heap[0].when if self._heap else None

    def _fire_until(self, limit: float) -> int:
        fired = 0
        while True:
            when = self.next_deadline()
            if when is None or when > limit:
                return fired
            h = heapq.heappop(self._heap)
            self._now = max(self._now, h.when)
            h.fn(*h.args)
            fired += 1

    def advance(self, dt: float) -> int:
        """Move time forward by ``dt`` s, firing the timers due; returns how many fired."""
        if dt < 0:
            raise ValueError(f"time does not run backwards (advance by {dt})")
        target = self._now + dt
        fired = self._fire_until(target)
        self._now = target
        return fired

    def run(self, until: float | None = None) -> int:
        """Jump from deadline to deadline until no timer is left (or time ``until``)."""
        fired = self._fire_until(float("inf") if until is None else until)
        if until is not None and until > self._now:
            self._now = until
        return fired
