"""The in-process runner: a batch of episodes of one task and one method, stepped together.

Each episode of the batch may have its own channel settings and seed; the loop below is the
whole protocol of one step, the same sequence the networked roles follow (DESIGN.md, Clocks).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from agentcomm.channel import Channel, Delivery, Transmission
from agentcomm.channel.rules import NOT_SENT
from agentcomm.core import EncodeContext, Method, Outgoing, Policy, PolicyInput, Task, World
from agentcomm.settings import ChannelSettings


@dataclass
class BatchResult:
    """Per-episode results of one batch: the task's scores and the measured load per step."""

    scores: dict[str, np.ndarray]
    messages_per_step: np.ndarray
    payload_bits_per_step: np.ndarray
    wire_bytes_per_step: np.ndarray
    sent_fraction: np.ndarray            # fraction of (link, step) slots with a copy sent
    trace: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class StepView:
    """What one step produced, handed to ``on_step`` after the world advanced (the recorder
    writes it; ``world`` is the state after the step)."""

    t: int
    world: World
    obs: np.ndarray
    out: Outgoing
    tx: Transmission
    delivery: Delivery
    actions: np.ndarray
    received: np.ndarray | None = None  # what each agent's method decoded (the recorder)


def run_batch(task: Task, method: Method, settings: Sequence[ChannelSettings],
              seeds: Sequence[int] | np.ndarray, *, trace: bool = False,
              channel: Channel | None = None,
              on_step: Callable[[StepView], None] | None = None,
              policy: Policy | None = None) -> BatchResult:
    """Run ``len(seeds)`` episodes, episode ``i`` under ``settings[i]`` with seed ``seeds[i]``.

    With ``trace`` the per-step facts the failure-mode tagging needs are kept (targets, decoded
    directives, positions, deliveries, team output).  ``channel`` replaces the seeded channel
    (replay drives one from a recording); ``on_step`` sees every step (the recorder).  This is
    the only episode loop in process: recording and replay run through it too.  ``policy``
    replaces the task's scripted ``act`` (issue 17); it acts for the whole batch at once.
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    e = len(seeds)
    if len(settings) != e:
        raise ValueError(f"{len(settings)} settings for {e} seeds")
    topo = task.topology
    world = task.reset(seeds)
    if channel is None:
        channel = Channel(settings, seeds, topo, task.n_steps, method.copies, task.dim)
    slots = topo.inbox_links.shape[1]
    state = method.init_state(e, task.n_agents, slots, task.dim)
    agents = np.arange(task.n_agents)
    budget = channel.params.budget_bits
    sent_slots = np.zeros(e, dtype=np.int64)
    rec: dict[str, list[np.ndarray]] = {}
    ages = None
    if policy is not None and policy.uses_age:
        from agentcomm.tasks.policy import MessageAges

        ages = MessageAges(e, task.n_agents, slots)

    for t in range(task.n_steps):
        obs = task.observe(world, t)
        sources = task.sources(world, obs, t)
        vectors = task.compose(sources)
        out = method.encode(vectors, EncodeContext(step=t, budget_bits=budget))
        tx = channel.transmit(t, out)
        delivery = channel.deliver(t)
        inbox = channel.inbox(delivery)
        received = method.decode(state, inbox, t)
        if policy is None:
            actions = task.act(obs, received, seeds, agents, t)
        else:
            age = ages.update(inbox, t) if ages is not None else None
            actions = policy.act(task, PolicyInput(obs, received, seeds, agents, t, age))
        if trace:
            _record(rec, task, world, obs, sources, received, actions, tx, delivery, seeds, t)
        task.advance(world, actions, t)
        if on_step is not None:
            on_step(StepView(t, world, obs, out, tx, delivery, actions, received))
        sent_slots += (tx.reason != NOT_SENT).any(axis=-1).sum(axis=-1)

    steps = float(task.n_steps)
    load = channel.load
    result = BatchResult(
        scores=task.score(world),
        messages_per_step=load.messages / steps,
        payload_bits_per_step=load.payload_bits / steps,
        wire_bytes_per_step=load.wire_bytes / steps,
        sent_fraction=sent_slots / (steps * max(topo.n_links, 1)),
    )
    if trace:
        result.trace = {k: np.stack(v, axis=1) for k, v in rec.items()}
        if "progress" in world.arrays:  # goals reached after the last step (progress is per start)
            result.trace["final_progress"] = world["progress"].copy()
    return result


def _record(rec, task, world, obs, sources, received, actions, tx, delivery, seeds, t) -> None:
    """Per-step trace rows, axis 1 = step once stacked."""
    from agentcomm.tasks.grid import decode_directive

    def put(key: str, value: np.ndarray) -> None:
        rec.setdefault(key, []).append(np.asarray(value).copy())

    put("present", delivery.present)
    put("stale", delivery.stale)
    put("send_step", delivery.send_step)
    put("reason", tx.reason)
    if "pos" in world.arrays:
        agents = np.arange(task.n_agents)
        put("pos", obs)
        put("goal", sources[..., 0])
        put("directive", decode_directive(received, seeds, agents, t))
        put("progress", world["progress"])
    else:
        put("team", actions.max(axis=1) >= 0.5)
        put("own", obs.max(axis=1) >= 0.5)
        put("objects", task.object_map(world))
