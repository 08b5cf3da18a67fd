"""The realtime proxy's release timers (agentcomm.roles.realtime.ReleaseTimers) on a fake
loop: they wake the lead early and call their function only once the clock says it is due.
No sleeping: the fake clock moves a step each time it is read."""

from __future__ import annotations

from agentcomm.roles.realtime import RELEASE_LEAD_S, ReleaseTimers


class FakeLoop:
    """``time()`` moves 10 us per read; ``call_at`` records what it was asked."""

    def __init__(self, start: float) -> None:
        self.now, self.reads, self.timers = start, 0, []

    def time(self) -> float:
        self.reads += 1
        self.now += 1e-5
        return self.now

    def call_at(self, when, fn, *args):
        self.timers.append((when, fn, args))
        return object()


def test_a_release_timer_wakes_the_lead_early_and_fires_when_due_never_before() -> None:
    loop = FakeLoop(start=0.0)
    fired: list[tuple[str, float]] = []
    ReleaseTimers(loop).call_at(1.0, lambda what: fired.append((what, loop.now)), "copy")
    (when, fn, args), = loop.timers
    assert abs(when - (1.0 - RELEASE_LEAD_S)) < 1e-12  # the loop is asked to wake early
    loop.now = when  # the loop wakes at that time (or later)
    fn(*args)
    assert len(fired) == 1 and fired[0][0] == "copy"
    assert 1.0 <= fired[0][1] < 1.0 + 2e-5  # not before its time, and at it
    assert loop.reads >= RELEASE_LEAD_S / 1e-5  # it waited on the clock for the rest


def test_a_release_timer_woken_after_its_time_fires_at_once() -> None:
    loop = FakeLoop(start=0.0)
    fired: list[float] = []
    ReleaseTimers(loop).call_at(1.0, lambda: fired.append(loop.now))
    (_, fn, args), = loop.timers
    loop.now = 1.5  # a late wake-up (a loaded host): no waiting
    fn(*args)
    assert fired and loop.reads == 1
