"""The event loop every role process runs on: asyncio's selector loop on ``select()``.

asyncio's default selector on Linux is epoll, whose timeout is whole milliseconds, rounded
up (``selectors.EpollSelector.select``): every timer (a held copy's release, an agent's
deadline) then fired 0-1 ms after it was due, 1-2 ms under load, and that was most of the
proxy's delay beyond the emulated one (issue 11; ``benchmarks/realtime_latency.py``).
``select()`` takes its timeout in microseconds, so a timer wakes the loop when it is due
(within the kernel's timer slack, 50 us by default).  A role's loop watches only a few file
descriptors (its self-pipe: Zenoh's callbacks and signals wake it through that), far below
``select()``'s limit, so its cost does not matter here.  ``AGENTCOMM_EPOLL_LOOP=1`` runs
asyncio's default loop instead (for comparisons: ``benchmarks/realtime_latency.py --compare``).
"""

from __future__ import annotations

import asyncio
import os
import selectors
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


def precise_loop() -> asyncio.AbstractEventLoop:
    """A new event loop whose timers wake it with microsecond timeouts."""
    if os.environ.get("AGENTCOMM_EPOLL_LOOP"):
        return asyncio.new_event_loop()
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


def run(coro: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(coro)`` on :func:`precise_loop`."""
    with asyncio.Runner(loop_factory=precise_loop) as runner:
        return runner.run(coro)


__all__ = ["precise_loop", "run"]
