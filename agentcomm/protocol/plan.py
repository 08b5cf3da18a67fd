"""A networked run's plan: the episodes of a :class:`BenchSettings`, in ``bench`` order, each
with the facts its result row needs; and merging what the roles were started with."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from agentcomm.bench.conditions import BenchSettings, Condition
from agentcomm.bench.sweep import EpisodeRecord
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


def plan_episodes(settings: BenchSettings, *, clock: str = "lockstep",
                  truth: bool = False) -> list[PlannedEpisode]:
    """Every episode of ``settings`` in the order ``run_bench`` reports them; episode ids are
    positions in this list."""
    out: list[PlannedEpisode] = []
    conditions = settings.conditions()
    for task in settings.tasks:
        for method in settings.methods:
            for cond in conditions:
                for e, seed in enumerate(settings.seeds()):
                    spec = EpisodeSpec(
                        episode=len(out), seed=seed, task=task, n_agents=settings.n_agents,
                        method=method, settings=cond.channel,
                        task_params=settings.task_params.get(task, {}),
                        method_params=settings.method_params.get(method, {}),
                        truth=truth, clock=clock, step_ms=cond.channel.step_ms,
                        policy=settings.policy)
                    out.append(PlannedEpisode(spec, cond, cond.label, e))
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
