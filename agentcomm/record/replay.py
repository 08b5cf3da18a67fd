"""Re-running recorded episodes in process against the recorded channel realization.

Episodes are grouped by (task, method) and each group runs as one batch through a
:class:`~agentcomm.record.trace.TraceChannel`, so replaying a whole file costs about as much as
running it in process.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agentcomm.bench.runner import BatchResult
from agentcomm.channel.schedule import with_live_changes
from agentcomm.core import Method, Policy, Task
from agentcomm.methods import make_method
from agentcomm.record.reader import Episode, Recording
from agentcomm.record.trace import Decisions, TraceChannel, realtime_arrivals, run_episodes
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.tasks.policy import make_policy

#: Scores agree when equal to this absolute tolerance (they are sums of exact fractions).
TOLERANCE = 1e-9


class ReplayError(ValueError):
    """The recording lacks what a replay needs; the message says what and how to fix it."""


@dataclass
class Group:
    """Episodes of one (task, method) replayed together."""

    task: Task
    method: Method
    recorded_method: str
    episodes: list[int]
    seeds: list[int]
    settings: list[ChannelSettings]
    policy: Policy | None = None  # the recorded --policy (issue 17); None: scripted
    result: BatchResult | None = None
    from_log: int = 0


@dataclass
class Outcome:
    episode: int
    seed: int
    condition: str
    method: str
    recorded_method: str
    recorded: dict[str, float] | None
    replayed: dict[str, float]

    @property
    def match(self) -> bool | None:
        """None when the recording has no result for the episode (it did not finish)."""
        if self.recorded is None or self.method != self.recorded_method:
            return None
        keys = set(self.recorded) & set(self.replayed)
        return bool(keys) and all(
            math.isclose(self.recorded[k], self.replayed[k], rel_tol=0, abs_tol=TOLERANCE)
            for k in keys)


@dataclass
class Replay:
    groups: list[Group]
    outcomes: list[Outcome]
    skipped: dict[int, str] = field(default_factory=dict)

    @property
    def mismatches(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.match is False]


def _task(start: dict[str, Any]) -> Task:
    t = start.get("task")
    if not isinstance(t, dict) or "name" not in t:
        raise ReplayError("episode start lacks the task (name, settings): the recorder was not "
                          "given them; re-record with a current agentcomm")
    return make_task(t["name"], **t.get("settings", {}))


def build_groups(rec: Recording, method: str | None = None,
                 params: dict[str, Any] | None = None,
                 episodes: set[int] | None = None, *,
                 seeded: bool = False) -> tuple[list[Group], dict[int, str]]:
    """Episodes grouped by (task, method).  ``seeded``: the caller re-runs lockstep episodes
    from their seeds (agentcomm.record.verify), which reproduces every channel model, so only
    realtime episodes with models the log cannot drive are skipped."""
    groups: dict[str, Group] = {}
    skipped: dict[int, str] = {}
    for eid, ep in rec.episodes.items():
        if episodes is not None and eid not in episodes:
            continue
        if ep.start is None:
            skipped[eid] = "no episode start record (lost before the first complete chunk)"
            continue
        st = ep.start
        if "channel" not in st:
            skipped[eid] = "episode start lacks the channel settings"
            continue
        m = st.get("method") or {}
        key = json.dumps([st.get("task"), m, st.get("policy", "scripted")], sort_keys=True)
        g = groups.get(key)
        if g is None:
            try:
                task = _task(st)
                rec_name = m.get("name", "?")
                if method is None:
                    if "name" not in m:
                        raise ReplayError("episode start lacks the method; give --method")
                    meth = make_method(m["name"], **m.get("params", {}))
                else:
                    meth = make_method(method, **(params or {}))
                pol = make_policy(st.get("policy", "scripted"))
            except (ReplayError, ValueError, TypeError) as exc:
                skipped[eid] = str(exc)
                continue
            g = groups[key] = Group(task, meth, rec_name, [], [], [], pol)
        ch = ChannelSettings.from_dict(st["channel"])
        if ep.live:  # changed live (agentcomm ctl set): the same changes at the same steps
            ch = with_live_changes(ch, ep.live_changes())
        unsupported = _not_replayable(ch)
        if seeded and st.get("clock", "lockstep") != "realtime":
            unsupported = ""
        if unsupported:
            # The log's decisions replace loss and delay only; these models decide more
            # (queueing, second instances, flipped bits, changes), so a replay would differ.
            skipped[eid] = (f"replaying a run with {unsupported} is not supported yet "
                            "(docs/channel-models.md)")
            continue
        g.episodes.append(eid)
        g.seeds.append(int(st["seed"]))
        g.settings.append(ch)
    return list(groups.values()), skipped


def _not_replayable(ch: ChannelSettings) -> str:
    """The channel models of ``ch`` that a replay from the log cannot reproduce, as flags."""
    names = [flag for flag, on in (("--rate-bps", ch.rate_bps is not None),
                                   ("--trace-up", ch.trace_up is not None),
                                   ("--trace-down", ch.trace_down is not None),
                                   ("--duplicate", ch.duplicate > 0), ("--ber", ch.ber > 0),
                                   ("--schedule or live changes of "
                                    + ", ".join(_not_logged(ch)), bool(_not_logged(ch))))
             if on]
    return ", ".join(names)


#: Settings whose decisions the log holds (loss and delay): a schedule or live change of
#: these alone replays from the log exactly.
LOGGED = frozenset({"loss", "burst", "burst_reading", "gemodel", "loss_state", "latency_ms",
                    "async_steps", "jitter_ms", "jitter_dist", "jitter_corr", "reorder"})


def _not_logged(ch: ChannelSettings) -> list[str]:
    """Settings a schedule (or live change) of ``ch`` sets that the log does not decide."""
    return sorted({name for c in ch.schedule or () for name, _ in c.values} - LOGGED)


def run_group(g: Group, rec: Recording, *, trace: bool = False) -> BatchResult:
    task, method = g.task, g.method
    decisions = []
    for i, e in enumerate(g.episodes):
        ep = rec.episodes[e]
        rx = ep.rx
        if (ep.start or {}).get("clock") == "realtime" and ep.releases:
            rx = realtime_arrivals(ep.tx, ep.releases, _obs_times(ep, task.n_steps,
                                                                   g.settings[i].step_ms),
                                   int(g.settings[i].step_ms * 1e6), task.n_steps)
        decisions.append(Decisions.from_records(ep.tx, rx, task.topology))
    channel = TraceChannel(g.settings, np.asarray(g.seeds), task.topology, task.n_steps,
                           method.copies, task.dim, decisions)
    g.from_log = channel.from_log
    g.result = run_episodes(task, method, g.settings, g.seeds, channel=channel, trace=trace,
                            episodes=g.episodes, policy=g.policy)
    return g.result


def _obs_times(ep: Episode, n_steps: int, step_ms: float) -> list[int]:
    """When each step's observations went out: the truth of the step before (the
    environment publishes it right before the next observations), else the start plus
    whole step periods."""
    base = ep.start_ns or ep.first_ns or 0
    step_ns = int(step_ms * 1e6)
    out = []
    for s in range(n_steps):
        t = ep.truth_ns.get(s - 1) if s > 0 else None
        if s == 0 and ep.truth_ns.get(0) is not None:
            # The environment ticks every step period from step 0's observations, which go
            # out a step period after the start (issue 11's warm-up): one period before the
            # truth of step 0.
            t = ep.truth_ns[0] - step_ns
        out.append(t if t is not None else base + s * step_ns)
    return out


def replay(rec: Recording, method: str | None = None, params: dict[str, Any] | None = None, *,
           trace: bool = False, episodes: set[int] | None = None) -> Replay:
    groups, skipped = build_groups(rec, method, params, episodes)
    outcomes: list[Outcome] = []
    for g in groups:
        res = run_group(g, rec, trace=trace)
        for i, eid in enumerate(g.episodes):
            ep: Episode = rec.episodes[eid]
            # The proxy's end record (the load) and the result (the scores) are separate
            # records: a run killed between them leaves an end without scores, which is a
            # result not recorded (nothing to compare), not a result that differs.
            recorded = None
            if ep.end is not None and ep.end.get("scores"):
                recorded = {k: float(v) for k, v in ep.end["scores"].items()
                            if isinstance(v, (int, float))} or None
            outcomes.append(Outcome(
                eid, g.seeds[i], g.settings[i].label(), g.method.name, g.recorded_method,
                recorded, {k: float(v[i]) for k, v in res.scores.items()}))
    outcomes.sort(key=lambda o: o.episode)
    return Replay(groups, outcomes, skipped)
