"""The event loop the role processes run on (agentcomm.roles.loop, issue 11): a selector loop
on ``select()``, whose timeouts are microseconds, not epoll's whole milliseconds; the run
leaves no task behind.  Timing itself is measured in benchmarks/realtime_latency.py."""

from __future__ import annotations

import asyncio
import selectors
import sys

import pytest

from agentcomm.roles import loop


async def _selector_and_result() -> tuple[type, int]:
    running = asyncio.get_running_loop()
    return type(running._selector), 7  # type: ignore[attr-defined]


def test_roles_run_on_select_and_get_the_coroutines_result(monkeypatch) -> None:
    monkeypatch.delenv("AGENTCOMM_EPOLL_LOOP", raising=False)
    assert loop.run(_selector_and_result()) == (selectors.SelectSelector, 7)


def test_the_comparison_switch_gives_asyncios_default_loop(monkeypatch) -> None:
    monkeypatch.setenv("AGENTCOMM_EPOLL_LOOP", "1")
    kind, _ = loop.run(_selector_and_result())
    assert kind is type(selectors.DefaultSelector())


@pytest.mark.parametrize("python", [(3, 10, 0), sys.version_info[:3]])
def test_tasks_left_running_are_cancelled_at_the_end(monkeypatch, python) -> None:
    # The 3.10 path (no asyncio.Runner) must tear down as asyncio.run does.
    monkeypatch.setattr(sys, "version_info", python)
    cancelled = []

    async def forever(started: asyncio.Event) -> None:
        started.set()
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            cancelled.append(True)
            raise

    async def main() -> int:
        started = asyncio.Event()
        asyncio.get_running_loop().create_task(forever(started))
        await started.wait()  # the task is running when main returns
        return 3

    assert loop.run(main()) == 3
    assert cancelled == [True]


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="needs Linux: prctl(PR_SET_TIMERSLACK) exists only there")
def test_the_loops_thread_asks_for_the_least_timer_slack(monkeypatch) -> None:
    """The loop's thread ends its timeouts on time (1 ns of slack, not the default 50 us)."""
    monkeypatch.delenv("AGENTCOMM_EPOLL_LOOP", raising=False)
    import ctypes
    import threading

    libc = ctypes.CDLL(None, use_errno=True)
    slack: list[int] = []

    def in_thread() -> None:  # a thread of its own: the test process keeps its slack
        libc.prctl(29, 50_000, 0, 0, 0)  # PR_SET_TIMERSLACK: the kernel's default
        before = libc.prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
        loop.precise_loop().close()
        slack.extend([before, libc.prctl(30, 0, 0, 0, 0)])

    t = threading.Thread(target=in_thread)
    t.start()
    t.join(10)
    assert slack == [50_000, 1]


class _FakeLoop:
    """``call_at`` and ``time`` of an event loop, on a clock that moves ``tick`` s at every
    reading (as the wall clock does while a timer spins)."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick, self.scheduled, self.readings = 0.0, tick, [], 0

    def time(self) -> float:
        self.readings += 1
        self.now += self.tick
        return self.now

    def call_at(self, when, fn, *args):
        handle = asyncio.TimerHandle(when, fn, args, self)  # type: ignore[arg-type]
        self.scheduled.append(handle)
        return handle

    def get_debug(self) -> bool:
        return False

    def _timer_handle_cancelled(self, handle) -> None:  # asyncio.TimerHandle.cancel calls it
        pass


def test_the_proxys_release_timers_wake_early_and_fire_when_due() -> None:
    """``SpinTimers`` (the proxy's release timers): the loop wakes ``SPIN_S`` before the due
    time and the callback runs at the first reading of the clock at or after it, never
    before; a timer already due runs at once; cancelling the returned handle cancels it."""
    from agentcomm.roles.realtime import SPIN_S, SpinTimers

    fake = _FakeLoop(tick=1e-5)
    timers = SpinTimers(fake)  # type: ignore[arg-type]
    fired: list[tuple[float, str]] = []
    timers.call_at(1.0, lambda tag: fired.append((fake.now, tag)), "due")
    (handle,) = fake.scheduled
    assert handle.when() == pytest.approx(1.0 - SPIN_S)
    fake.now = handle.when()              # the loop wakes at the early time
    handle._run()
    assert len(fired) == 1 and fired[0][1] == "due"
    assert 1.0 <= fired[0][0] < 1.0 + 2e-5  # at its time, within one reading of the clock
    assert fake.readings >= SPIN_S / 1e-5   # it waited on the clock, not on the kernel

    late = SpinTimers(_FakeLoop(tick=1e-5))  # type: ignore[arg-type]
    late.loop.now = 5.0                   # woken after the due time: no wait
    late.call_at(2.0, lambda: fired.append((late.loop.now, "late")))
    late.loop.scheduled[0]._run()
    assert fired[-1][1] == "late" and late.loop.readings == 1

    gone = timers.call_at(3.0, lambda: fired.append((0.0, "cancelled")))
    gone.cancel()
    assert gone.cancelled() and fake.scheduled[-1].cancelled()
