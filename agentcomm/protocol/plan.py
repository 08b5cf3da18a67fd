"""A networked run's plan: the episodes of a :class:`BenchSettings`, in ``bench`` order, each
with the facts its result row needs; and merging what the roles were started with."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from agentcomm.bench.conditions import BenchSettings, Condition
from agentcomm.bench.sweep import EpisodeRecord, unique_episodes
from agentcomm.protocol.fidelity import EpisodeFidelity
from agentcomm.protocol.lockstep import EpisodeSpec
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.tasks import make_task
from agentcomm.wire import COORDINATOR


@dataclass(frozen=True)
class PlannedEpisode:
    spec: EpisodeSpec
    condition: Condition
    label: str
    index: int  # episode index e within its condition


@dataclass(frozen=True)
class ReportedRow:
    """One row of the results, in ``bench`` order: the planned episode whose result it is,
    under the condition it is reported for (a silent method's episode stands for all)."""

    episode: int
    condition: Condition
    label: str


def silent(method: str, params: dict[str, Any]) -> bool:
    """Whether a registry method sends nothing (``copies == 0``, no-comm): its episodes are the
    same under every impairment, so they run once, on a quiet channel, as in ``run_bench``.
    A user's method (``package.module:Class``) is not imported here (the environment and proxy
    hosts of a LAN run need not have it), so it runs under every condition."""
    if ":" in method:
        return False
    from agentcomm.methods import make_method
    return make_method(method, **params).copies == 0


def _layout(settings: BenchSettings, clock: str, truth: bool
            ) -> tuple[list[PlannedEpisode], list[ReportedRow]]:
    planned: list[PlannedEpisode] = []
    rows: list[ReportedRow] = []
    conditions = settings.conditions()
    seeds = settings.seeds()
    quiet = ChannelSettings(step_ms=settings.channel.step_ms)  # run_bench's silent channel
    for task in settings.tasks:
        for method in settings.methods:
            params = settings.method_params.get(method, {})
            once = silent(method, params) and len(conditions) > 1
            # Each distinct (channel, seed) runs once, as in run_bench, and is reported under
            # every condition that has it: the level 0 of every swept dimension is the same
            # clean channel, and a silent method sees the quiet one under every condition.
            key_of, keys = unique_episodes(
                [quiet if once else c.channel for c in conditions], seeds)
            episode_of: dict[int, int] = {}  # index in keys -> episode id
            for ci, cond in enumerate(conditions):
                for e, seed in enumerate(seeds):
                    k = key_of[(ci, e)]
                    if k in episode_of:
                        rows.append(ReportedRow(episode_of[k], cond, cond.label))
                        continue
                    channel = keys[k][0]
                    spec = EpisodeSpec(
                        episode=len(planned), seed=seed, task=task,
                        n_agents=settings.n_agents, method=method, settings=channel,
                        task_params=settings.task_params.get(task, {}),
                        method_params=params, truth=truth, clock=clock,
                        step_ms=channel.step_ms, policy=settings.policy)
                    episode_of[k] = spec.episode
                    rows.append(ReportedRow(spec.episode, cond, cond.label))
                    planned.append(PlannedEpisode(spec, cond, cond.label, e))
    return planned, rows


def why_fewer(settings: BenchSettings) -> str:
    """Why ``settings`` plans fewer episodes than it has result rows, for ``up``'s summary
    line ("" when it does not)."""
    conditions = settings.conditions()
    why = []
    if len(conditions) > 1 and any(silent(m, settings.method_params.get(m, {}))
                                   for m in settings.methods):
        why.append("a method that sends nothing runs once for every condition")
    if len(settings.sweep) > 1 and len({c.channel for c in conditions}) < len(conditions):
        why.append("the clean level 0 of the swept dimensions runs once for all of them")
    return "; ".join(why)


def plan_episodes(settings: BenchSettings, *, clock: str = "lockstep",
                  truth: bool = False) -> list[PlannedEpisode]:
    """The episodes a networked run of ``settings`` runs, in the order ``run_bench`` reports
    them; episode ids are positions in this list.  Episodes that ``run_bench`` runs once run
    once here: the same channel and seed under several conditions (the level 0 of every
    swept dimension), and a silent method (no-comm: :func:`silent`) under every condition;
    :func:`report_rows` reports each under every condition that has it."""
    return _layout(settings, clock, truth)[0]


@dataclass(frozen=True)
class Shard:
    """Which of a run's planned episodes one pipeline runs (``up --shards K``): episode ids
    ``index``, ``index + count``, ...  Round robin, not contiguous blocks, because the
    episodes of one condition are consecutive and cost alike, so every pipeline gets the
    same mix of tasks, methods and levels and they finish together."""

    index: int = 0
    count: int = 1

    def __post_init__(self) -> None:
        if not (self.count >= 1 and 0 <= self.index < self.count):
            raise ValueError(f"shard {self.index} of {self.count}: need 0 <= index < count")

    def holds(self, episode: int) -> bool:
        return episode % self.count == self.index

    def of(self, planned: list[PlannedEpisode]) -> list[PlannedEpisode]:
        return [p for p in planned if self.holds(p.spec.episode)]


#: A long run, from this many planned episodes on, gets ``up``'s automatic settings for
#: throughput (``--shards auto``, ``--concurrency auto``): a pipeline's start-up costs about
#: 3 CPU s and an episode through the processes about 0.04, so below a few hundred episodes
#: a second pipeline costs more than it gains (docs/decisions.md, "`up`'s automatic
#: pipelines and batch size").
LONG_RUN = 1000
#: Episodes in flight per pipeline: the README's first command (150 episodes) was measured
#: fastest at 16; a long lockstep run uses about 30 % less CPU at 64 (bigger frames per step).
CONCURRENCY_SHORT = 16
CONCURRENCY_LONG = 64
#: ``--shards auto`` makes at most this many pipelines (each is 3 + agents processes).
AUTO_SHARDS_MAX = 8


def auto_shards(episodes: int, cores: int, *, lockstep: bool, recording: bool,
                local: bool) -> int:
    """How many pipelines ``up --shards auto`` runs: one per usable core for a long lockstep
    run that records nothing and starts every role here, else one.

    One pipeline keeps about 1.3 of two cores busy (a lockstep step is a chain with two
    serial stages), two keep both busy, with results identical to one.  Not where the split
    would change what the user gets: a recording (one file per pipeline is not supported),
    a realtime run (more processes on the cores is host lateness, which the fidelity monitor
    would flag), or roles on other hosts (each pipeline has its own loopback hub)."""
    if not (lockstep and not recording and local) or episodes < LONG_RUN:
        return 1
    return max(1, min(cores, AUTO_SHARDS_MAX, episodes))


def auto_concurrency(episodes: int, *, lockstep: bool) -> int:
    """Episodes in flight per pipeline for ``up --concurrency auto``: more for a long
    lockstep run (a step's copies of more episodes share one frame); a realtime run keeps
    the short run's, as every episode in flight is load on the host's timing."""
    return CONCURRENCY_LONG if lockstep and episodes >= LONG_RUN else CONCURRENCY_SHORT


def report_rows(settings: BenchSettings) -> list[ReportedRow]:
    """The rows of the results of ``settings``, in ``run_bench`` order (one per condition and
    seed), each naming the planned episode that gives its result."""
    return _layout(settings, "lockstep", False)[1]


def report(settings: BenchSettings, records: Mapping[int, EpisodeRecord]) -> list[EpisodeRecord]:
    """The result rows from the records of the planned episodes (by episode id): a silent
    method's record is copied under each condition, as ``run_bench`` does.  A row whose
    episode has no record (a run cut short) is left out."""
    out = []
    for row in report_rows(settings):
        rec = records.get(row.episode)
        if rec is None:
            continue
        c = row.condition
        if (rec.impairment, rec.level, rec.condition) != (c.impairment, c.level, row.label):
            rec = replace(rec, impairment=c.impairment, level=c.level, severity=c.severity,
                          condition=row.label)
        out.append(rec)
    return out


def needs_coordinator(settings: BenchSettings) -> bool:
    return any(COORDINATOR in make_task(t, n_agents=settings.n_agents).topology.message_sender
               for t in settings.tasks)


def record_of(p: PlannedEpisode, scores: dict[str, float], load: dict[str, Any],
              fidelity: EpisodeFidelity | None = None) -> EpisodeRecord:
    """The result row, computed exactly as the in-process runner does; a realtime episode's
    ``fidelity`` (agentcomm/protocol/fidelity.py) fills the timing columns."""
    steps = float(load["n_steps"])
    cond, spec = p.condition, p.spec
    f = fidelity or EpisodeFidelity()
    return EpisodeRecord(
        task=spec.task, method=spec.method, impairment=cond.impairment, level=cond.level,
        severity=cond.severity, condition=p.label, episode=p.index, seed=spec.seed,
        performance=scores["performance"], precision=scores.get("precision"),
        recall=scores.get("recall"), messages_per_step=load["messages"] / steps,
        payload_bits_per_step=load["payload_bits"] / steps,
        wire_bytes_per_step=load["wire_bytes"] / steps,
        sent_fraction=float(load["sent_slots"] / (steps * max(load["n_messages"], 1))),
        late_copies=f.late_copies, late_actions=f.late_actions, overrun_steps=f.overrun_steps,
        max_lateness_ms=round(f.max_lateness_ms, 3), max_queue=f.max_queue,
        timing_flagged=f.flagged)


def merge_claims(settings: BenchSettings, given: set[str],
                 claims: list[dict[str, Any]]) -> tuple[BenchSettings, bool]:
    """Fold the options other roles were started with into the plan (LAN runs: ``agentcomm
    proxy --loss 0.5``, ``agentcomm agent --method resilient``); disagreement is an error that
    names the roles.  Returns the settings and whether any role wants ground truth."""
    truth = any(c.get("truth") for c in claims)
    methods = {}
    channels = {}
    for c in claims:
        who = f"{c.get('role')} {c.get('id')} (pid {c.get('pid')})"
        if c.get("method") is not None:
            methods[who] = (c["method"], tuple(sorted((c.get("method_params") or {}).items())))
        if c.get("channel") is not None:
            channels[who] = ChannelSettings.from_dict(c["channel"])
    if methods:
        values = set(methods.values())
        if "method" in given:
            values.add(("|".join(settings.methods), ()))
        names = {v[0] for v in values}
        if len(names) > 1:
            raise SettingsError("roles disagree on the method: " + "; ".join(
                f"{w}: {v[0]}" for w, v in methods.items())
                + (f"; env: {', '.join(settings.methods)}" if "method" in given else "")
                + ". Start them with the same --method")
        name = names.pop()
        params = dict(next(iter(methods.values()))[1])
        settings = replace(settings, methods=(name,),
                           method_params={name: params} if params else settings.method_params)
    if channels:
        values = set(channels.values())
        if "channel" in given:
            values.add(settings.channel)
        if len(values) > 1:
            raise SettingsError("roles disagree on the channel: " + "; ".join(
                f"{w}: {v.label()}" for w, v in channels.items())
                + (f"; env: {settings.channel.label()}" if "channel" in given else "")
                + ". Give the impairment flags to one role only (the proxy or the env)")
        settings = replace(settings, channel=values.pop())
    return settings, truth
