"""The virtual clock of the protocol tests (agentcomm.protocol.clock)."""

from __future__ import annotations

import pytest

from agentcomm.protocol.clock import VirtualClock


def test_timers_fire_in_deadline_order_with_now_at_their_deadline() -> None:
    clock = VirtualClock()
    seen: list[tuple[str, float]] = []
    clock.call_later(0.3, lambda: seen.append(("c", clock.now())))
    clock.call_later(0.1, lambda: seen.append(("a", clock.now())))
    clock.call_later(0.1, lambda: seen.append(("b", clock.now())))  # a tie: set order
    assert clock.advance(0.2) == 2
    assert seen == [("a", 0.1), ("b", 0.1)] and clock.now() == pytest.approx(0.2)
    assert clock.run() == 1
    assert seen[-1] == ("c", 0.3)


def test_a_cancelled_timer_never_fires_and_timers_may_set_timers() -> None:
    clock = VirtualClock()
    seen: list[float] = []
    h = clock.call_later(1.0, seen.append, -1.0)
    h.cancel()

    def tick(n: int) -> None:
        seen.append(clock.now())
        if n:
            clock.call_later(0.5, tick, n - 1)

    clock.call_later(0.5, tick, 3)
    clock.run()
    assert seen == [0.5, 1.0, 1.5, 2.0]
    assert clock.next_deadline() is None


def test_run_until_stops_at_the_limit_and_time_never_runs_backwards() -> None:
    clock = VirtualClock(start=10.0)
    fired: list[float] = []
    clock.call_at(12.0, lambda: fired.append(clock.now()))
    clock.run(until=11.0)
    assert fired == [] and clock.now() == 11.0
    with pytest.raises(ValueError, match="backwards"):
        clock.advance(-1)
    clock.run()
    assert fired == [12.0]
