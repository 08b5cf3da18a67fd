"""An asyncio event loop on virtual time, for the role logic's timeouts (test-only).

``loop.time()`` is a :class:`~agentcomm.protocol.clock.VirtualClock`; when the loop would
sleep until its next timer with no I/O ready, the clock jumps there instead (Trio's
``MockClock(autojump_threshold=0)`` is the model).  A 30 s timeout therefore takes
microseconds, and the time at which something happened is exact.  A loop with no timer left
and no I/O within a few real seconds is a deadlock and fails loudly instead of hanging.
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine
from typing import Any

from agentcomm.protocol.clock import VirtualClock

DEADLOCK_S = 5.0  # real seconds without timers or I/O before the loop gives up


class _JumpingSelector(selectors.BaseSelector):
    def __init__(self, clock: VirtualClock) -> None:
        self._inner = selectors.DefaultSelector()
        self._clock = clock

    def register(self, fileobj, events, data=None):
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj):
        return self._inner.unregister(fileobj)

    def modify(self, fileobj, events, data=None):
        return self._inner.modify(fileobj, events, data)

    def get_map(self):
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()

    def select(self, timeout: float | None = None):
        ready = self._inner.select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer at all: only real I/O could wake us
            ready = self._inner.select(DEADLOCK_S)
            if not ready:
                raise RuntimeError(f"virtual loop: no timer and no I/O for {DEADLOCK_S:g} s "
                                   "(a wait without a timeout?)")
            return ready
        self._clock.advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """asyncio's selector loop whose clock is ``clock`` (virtual seconds)."""

    def __init__(self, clock: VirtualClock) -> None:
        super().__init__(_JumpingSelector(clock))
        self.clock = clock

    def time(self) -> float:
        return self.clock.now()


def run_virtual(coro: Coroutine[Any, Any, Any], clock: VirtualClock | None = None) -> Any:
    """Run ``coro`` to completion on a :class:`VirtualTimeLoop` (a fresh clock at 0 s)."""
    loop = VirtualTimeLoop(clock or VirtualClock())
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()
