"""The timing-fidelity rules in virtual time (agentcomm/protocol/fidelity.py, issue 11): an
on-time schedule is never flagged, a stalled one always is, the step clock is not dragged by
one late step, and the run's document counts what the rows say."""

from __future__ import annotations

import numpy as np

from agentcomm.bench.sweep import EpisodeRecord
from agentcomm.protocol.fidelity import (
    DEADLINE,
    EpisodeFidelity,
    LatenessMeter,
    StepClock,
    copy_late,
    due_step,
    slack_ms,
    step_overran,
    summarize,
    timing_line,
)

STEP = 0.040
SLACK_MS = slack_ms(STEP * 1000)  # 10 ms
HOLD = 0.100  # the proxy holds each copy 100 ms: due 2.5 steps later, before the deadline


def simulate(n_steps: int, jitter_ms: np.ndarray, stall: tuple[float, float] | None = None,
             ) -> EpisodeFidelity:
    """One realtime episode in virtual time: the env ticks every STEP, the agent acts at 0.75
    of the step, the proxy holds each copy 100 ms.  Every event happens at its due time plus
    the jitter; a process stopped during ``stall`` = (from, to) seconds runs what fell due
    in it at ``to``."""
    def at(due: float, k: int) -> float:
        now = due + jitter_ms[k % len(jitter_ms)] / 1000.0
        if stall and stall[0] <= now < stall[1]:
            now = stall[1]
        return now

    agent, proxy = LatenessMeter(SLACK_MS), LatenessMeter(SLACK_MS)
    a_clock, p_clock = StepClock(STEP), StepClock(STEP)
    overruns, late_copies, worst = 0, 0, 0.0
    for t in range(n_steps):
        start = t * STEP
        seen = at(start + 0.001, 3 * t)             # obs / copies reach the roles
        due = a_clock.observe(t, seen) + DEADLINE * STEP
        acted = at(due, 3 * t + 1)
        agent.event(due, acted)
        release = p_clock.observe(t, seen) + HOLD
        released = at(release, 3 * t + 2)
        proxy.event(release, released)
        late_copies += copy_late(released, p_clock, due_step(t, HOLD, STEP))
        tick = (t + 1) * STEP
        if t:  # step 0 is the warm-up
            over, late = step_overran(tick, acted + 0.0005, at(tick, 3 * t), SLACK_MS)
            overruns += over
            worst = max(worst, late)
    return EpisodeFidelity(late_copies=late_copies, late_actions=agent.late,
                           overrun_steps=overruns,
                           max_lateness_ms=max(worst, agent.max_lateness_ms,
                                               proxy.max_lateness_ms))


def test_an_on_time_schedule_is_not_flagged() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        f = simulate(50, rng.uniform(0.0, 0.8 * SLACK_MS, 64))
        assert not f.flagged, f
        assert f.max_lateness_ms <= SLACK_MS


def test_a_stopped_process_flags_the_episode_it_covers() -> None:
    rng = np.random.default_rng(1)
    for start in (0.1, 0.5, 1.3):
        f = simulate(50, rng.uniform(0.0, 1.0, 64), stall=(start, start + 0.2))
        assert f.flagged and f.max_lateness_ms >= 150, f
        assert f.late_actions and f.late_copies and f.overrun_steps


def test_the_step_clock_keeps_its_earliest_offset() -> None:
    c = StepClock(STEP)
    assert c.observe(0, 10.002) == 10.002
    assert c.observe(1, 10.500) == 10.002 + STEP   # a late step does not move the clock
    assert c.observe(2, 10.081) == 10.001 + 2 * STEP  # an earlier one does
    m = LatenessMeter(SLACK_MS)
    assert not m.event(1.0, 1.0 + SLACK_MS / 2000)
    assert m.event(1.0, 1.0 + 2 * SLACK_MS / 1000) and m.late == 1 and m.events == 2
    # a copy held 100 ms from step 3 is due in step 5; late once past step 5's deadline
    assert due_step(3, HOLD, STEP) == 5 and due_step(3, 2 * STEP, STEP) == 5
    assert not copy_late(c.start(5) + DEADLINE * STEP - 1e-4, c, 5)
    assert copy_late(c.start(5) + DEADLINE * STEP + 1e-4, c, 5)


def test_reports_merge_and_malformed_fields_count_zero() -> None:
    a = EpisodeFidelity.from_body({"late_copies": 2, "max_lateness_ms": 7.5, "max_queue": 3})
    b = EpisodeFidelity.from_body({"overrun_steps": True, "late_actions": "x",
                                   "max_lateness_ms": 9})
    m = a.merge(b)
    assert (m.late_copies, m.overrun_steps, m.late_actions, m.max_lateness_ms, m.max_queue) \
        == (2, 0, 0, 9.0, 3)
    assert m.flagged and not EpisodeFidelity.from_body(None).flagged
    assert m.to_body()["flagged"] is True


def test_the_run_document_counts_flagged_rows() -> None:
    def row(i: int, cond: str, f: EpisodeFidelity) -> EpisodeRecord:
        return EpisodeRecord("nav", "full", cond, None, 0.0, cond, i, i, 1.0, None, None,
                             1.0, 1.0, 1.0, 1.0, late_copies=f.late_copies,
                             overrun_steps=f.overrun_steps, max_lateness_ms=f.max_lateness_ms,
                             timing_flagged=f.flagged)
    rows = [row(0, "clean", EpisodeFidelity()),
            row(1, "clean", EpisodeFidelity(late_copies=3, max_lateness_ms=210.0)),
            row(0, "loss=0.5", EpisodeFidelity(max_lateness_ms=1.0))]
    doc = summarize(rows)
    assert (doc["late_copies"], doc["flagged_episodes"], doc["max_lateness_ms"]) == (3, 1, 210.0)
    assert [c["flagged_episodes"] for c in doc["conditions"]] == [1, 0]
    assert doc["flagged"] == [{"row": 1, "task": "nav", "method": "full", "condition": "clean",
                               "episode": 1}]
    assert "1 of 3 episodes flagged" in timing_line(doc, "realtime")
    assert timing_line(summarize(rows[:1]), "realtime").startswith("timing ok")
