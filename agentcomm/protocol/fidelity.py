"""Timing fidelity of a realtime run: did the emulator keep its own schedule? (issue 11)

Mininet-HiFi's rule, applied here: an emulation result is valid only if the emulator kept its
timing.  Under ``--clock realtime`` every role measures, per episode, how late its own timed
events were against the schedule (its step clock), and an episode in which the host rather
than the channel changed what was delivered is *flagged*:

* the proxy: every held copy is due at its step clock's time plus its emulated delay, in
  some step ``k``; released after the receiving agents' deadline in step ``k`` (they acted
  without it, though the channel delivered it in time), or after its episode ended, it is a
  **late copy**;
* an agent: it acts at its deadline (``DEADLINE`` of the step); acting when the step is
  already over (more than the slack ``(1 - DEADLINE) * step`` late: the process was busy or
  stopped) is a **late action**;
* the environment: a step whose actions came in, or whose next tick happened, more than the
  slack after the step's end is an **overrun step**.  Step 0 is the warm-up (roles build
  their episode when it starts): the environment's step clock starts from its actions.

Queue depths (the most messages a role found waiting at one wake-up) are reported beside.
Everything here is pure: times are passed in (seconds of any monotonic clock), so the rules
are tested in virtual time; the roles pass ``loop.time()``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

#: Fraction of the step period after its observation at which an agent acts.
DEADLINE = 0.75


def slack_ms(step_ms: float) -> float:
    """How late an action or a tick may be before the step it belongs to is over: the part
    of the step after the agents' deadline (10 ms at the default 40 ms step)."""
    return (1.0 - DEADLINE) * step_ms


@dataclass
class LatenessMeter:
    """Lateness of one role's timed events in one episode."""

    tolerance_ms: float = 10.0
    events: int = 0
    late: int = 0
    max_lateness_ms: float = 0.0

    def event(self, due_s: float, now_s: float) -> bool:
        """An event due at ``due_s`` happened at ``now_s``; True when it was late."""
        return self.late_by((now_s - due_s) * 1000.0)

    def late_by(self, lateness_ms: float) -> bool:
        """An event happened ``lateness_ms`` after it was due (the bridge's recordings hold
        the lateness itself); True when it was late."""
        self.events += 1
        if lateness_ms > self.max_lateness_ms:
            self.max_lateness_ms = lateness_ms
        if lateness_ms > self.tolerance_ms:
            self.late += 1
            return True
        return False


def copy_late(release_s: float, clock: StepClock, due_step: int) -> bool:
    """A copy due in step ``due_step`` released at ``release_s`` missed the receivers'
    deadline in that step (on the proxy's step clock)."""
    return release_s > clock.start(due_step) + DEADLINE * clock.step_s + 1e-9  # not rounding


def due_step(send_step: int, hold_s: float, step_s: float) -> int:
    """The step whose action uses a copy sent at ``send_step`` and held ``hold_s``, when its
    timer is on time: the first step whose receivers' deadline comes after its release (the
    realtime schedule's landing step, agentcomm.protocol.realtime)."""
    late = (hold_s - DEADLINE * step_s) / step_s
    return send_step + max(0, math.ceil(late - 1e-9))


class StepClock:
    """A role's estimate of when step ``t`` began: ``t0 + t * step_s``, where ``t0`` is the
    earliest offset seen so far (a step that arrived late does not move the clock; an early
    one shows the clock was later than thought).  Releases are scheduled against it, never by
    chaining sleeps, so one late event does not shift every later one."""

    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.t0: float | None = None

    def observe(self, t: int, now_s: float) -> float:
        """Step ``t`` is seen at ``now_s``; returns the step's nominal start."""
        offset = now_s - t * self.step_s
        if self.t0 is None or offset < self.t0:
            self.t0 = offset
        return self.start(t)

    def start(self, t: int) -> float:
        if self.t0 is None:
            raise ValueError("the step clock has not seen a step yet")
        return self.t0 + t * self.step_s


@dataclass(frozen=True)
class EpisodeFidelity:
    """One episode's timing, as it goes into results and recordings."""

    late_copies: int = 0
    late_actions: int = 0
    overrun_steps: int = 0
    max_lateness_ms: float = 0.0
    max_queue: int = 0

    @property
    def flagged(self) -> bool:
        """The host, not the channel, changed what was delivered or when agents acted."""
        return bool(self.late_copies or self.late_actions or self.overrun_steps)

    def to_body(self) -> dict[str, Any]:
        return {**asdict(self), "flagged": self.flagged}

    @staticmethod
    def from_body(body: dict[str, Any] | None) -> EpisodeFidelity:
        """From a role's report (missing or malformed fields count as zero)."""
        body = body or {}

        def num(k: str, typ: type) -> Any:
            v = body.get(k, 0)
            return typ(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else typ(0)

        return EpisodeFidelity(num("late_copies", int), num("late_actions", int),
                               num("overrun_steps", int), num("max_lateness_ms", float),
                               num("max_queue", int))

    def merge(self, other: EpisodeFidelity) -> EpisodeFidelity:
        return EpisodeFidelity(self.late_copies + other.late_copies,
                               self.late_actions + other.late_actions,
                               self.overrun_steps + other.overrun_steps,
                               max(self.max_lateness_ms, other.max_lateness_ms),
                               max(self.max_queue, other.max_queue))


def step_overran(due_s: float, actions_in_s: float, tick_s: float,
                 tolerance_ms: float) -> tuple[bool, float]:
    """The environment's check of one step: (overran, lateness ms).  The step was due to end
    at ``due_s``; its last action came in at ``actions_in_s`` and the next tick happened at
    ``tick_s``."""
    lateness_ms = (max(actions_in_s, tick_s) - due_s) * 1000.0
    return lateness_ms > tolerance_ms, lateness_ms


def summarize(records: list[Any]) -> dict[str, Any]:
    """The ``"fidelity"`` document of a run from its result rows (``EpisodeRecord``): totals,
    per condition, and the flagged episodes (position in the results, condition, index)."""
    keys = ("late_copies", "late_actions", "overrun_steps")

    def totals(rows: list[Any]) -> dict[str, Any]:
        out: dict[str, Any] = {k: sum(getattr(r, k) for r in rows) for k in keys}
        out["max_lateness_ms"] = max((r.max_lateness_ms for r in rows), default=0.0)
        out["max_queue"] = max((r.max_queue for r in rows), default=0)
        out["episodes"] = len(rows)
        out["flagged_episodes"] = sum(bool(r.timing_flagged) for r in rows)
        return out

    groups: dict[tuple, list[Any]] = {}
    for r in records:
        groups.setdefault((r.task, r.method, r.condition), []).append(r)
    return {**totals(records), "deadline": DEADLINE,
            "conditions": [{"task": t, "method": m, "condition": c, **totals(rows)}
                           for (t, m, c), rows in groups.items()],
            "flagged": [{"row": i, "task": r.task, "method": r.method,
                         "condition": r.condition, "episode": r.episode}
                        for i, r in enumerate(records) if r.timing_flagged]}


def timing_line(doc: dict[str, Any], clock: str) -> str:
    """The timing part of ``up``'s summary line."""
    if clock != "realtime":
        return "timing: lockstep (no timers)"
    if not doc["flagged_episodes"]:
        return f"timing ok (max lateness {doc['max_lateness_ms']:.1f} ms)"
    return (f"timing NOT ok: {doc['flagged_episodes']} of {doc['episodes']} episodes flagged "
            f"({doc['late_copies']} late copies, {doc['late_actions']} late actions, "
            f"{doc['overrun_steps']} overrun steps, max lateness "
            f"{doc['max_lateness_ms']:.0f} ms): the host, not the channel, changed them")


__all__ = ["DEADLINE", "EpisodeFidelity", "LatenessMeter", "StepClock", "copy_late",
           "due_step", "slack_ms", "step_overran", "summarize", "timing_line"]
