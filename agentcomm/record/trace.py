"""Episodes in process with a recorder attached, and the trace-driven channel that replays them.

:func:`run_episodes` runs :func:`agentcomm.bench.runner.run_batch` (the one episode loop) with
a supplied channel (a :class:`TraceChannel` for replay) and an observer (a
:class:`~agentcomm.record.writer.Recorder`) that gets the proxy's hooks for every episode.
:func:`record_in_process` uses it to write recordings without Zenoh.

:class:`TraceChannel` is a :class:`~agentcomm.channel.Channel` whose loss and delay decisions
come from a recording wherever the recording has them.  Everything else the channel does
(truncation, budgets, stale memory, conflicting evidence, which copy is handed) is a pure
function of the copies sent and the seed, so a replay of the recorded method reproduces the run
exactly, and another method meets the same channel realization: a copy it sends that the log
lacks (a second copy, a step the recorded method stayed silent) is decided by the seeded rules
as usual, which is exactly what the live channel would have done.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agentcomm.bench.runner import BatchResult, StepView, run_batch
from agentcomm.channel import Channel, rules
from agentcomm.core import Method, Policy, Task, Topology
from agentcomm.record import schemas as S
from agentcomm.record.writer import START_STEP, Recorder
from agentcomm.settings import ChannelSettings
from agentcomm.transport.keys import Keys
from agentcomm.wire import Encoding, encode_data

_ENCODING = {32: Encoding.F32, 4: Encoding.Q4}
RUN = "inproc"


def episode_settings(task: Task, method: Method, channel: ChannelSettings) -> dict[str, Any]:
    """What an episode start records: enough to rebuild task, method and channel."""
    return {"task": {"name": task.name, "settings": task.settings()},
            "method": {"name": method.name, "params": method.params()},
            "channel": channel.to_dict(), "n_steps": task.n_steps, "copies": method.copies,
            "dim": task.dim, "links": [{"sender": s, "receiver": r, "message": m}
                                        for s, r, m in task.topology.links]}


def truth_of(task: Task, world, obs, actions, e: int, step: int) -> dict[str, Any]:
    """Ground truth of episode row ``e`` after step ``step`` advanced the world: the keys the
    networked environment publishes (``pos``, ``progress``, ``goals`` or ``objects``, ``team``)
    plus each CP agent's own detections of the step."""
    w = world.arrays
    out: dict[str, Any] = {"step": step}
    if "pos" in w:
        out["pos"] = w["pos"][e].tolist()
        out["progress"] = w["progress"][e].tolist()
        out["goals"] = w["goals"][e].tolist()
    if "objects" in w:
        out["objects"] = w["objects"][e].tolist()
        out["team"] = np.flatnonzero(actions[e].max(axis=0) >= 0.5).tolist()
        out["detections"] = [np.flatnonzero(o >= 0.5).tolist() for o in obs[e]]
    return out


def decisions_of(task: Task, s: StepView, seeds: np.ndarray) -> list[list[dict[str, Any]]]:
    """Per episode row: what each node decided at step ``s.t`` (``/agentcomm/decisions``).

    NAV, SEARCH: the coordinator's directive to each agent (the cell its copy points to);
    each agent's decoded directive (-1: none, it random-walks) and its move (0 up, 1 down,
    2 left, 3 right, 4 stay).  CP: each agent's own detections, the cells its method decoded
    from the others, and its fused map (cells >= 0.5)."""
    from agentcomm.protocol.decisions import (
        agent_row,
        agent_values,
        coordinator_cells,
        coordinator_row,
    )

    e = len(seeds)
    n = task.n_agents
    out: list[list[dict[str, Any]]] = [[] for _ in range(e)]
    values = agent_values(task.name, s.obs, s.received, s.actions, seeds, np.arange(n), s.t)
    if task.name != "cp":
        links = task.topology.links
        cells = coordinator_cells(s.out.content)  # (E, M)
        receivers = [r for _, r, _ in links]
        for i in range(e):
            out[i].append(coordinator_row(receivers, [cells[i, m] for _, _, m in links]))
    for i in range(e):
        for k in range(n):
            out[i].append(agent_row(task.name, k, values[i, k]))
    return out


class _Row:
    """One episode's view (E=1) of a batch's Transmission or Delivery."""

    def __init__(self, obj, e: int) -> None:
        for k, v in vars(obj).items():
            setattr(self, k, v[e : e + 1])


def run_episodes(task: Task, method: Method, settings: Sequence[ChannelSettings],
                 seeds: Sequence[int] | np.ndarray, *, channel: Channel | None = None,
                 observer: Any = None, episodes: Sequence[int] | None = None,
                 trace: bool = False, run: str = RUN, policy: Policy | None = None) -> BatchResult:
    """:func:`run_batch` with the proxy's observer hooks for every episode (episode ids default
    to 0..E-1); ``channel`` may be a :class:`TraceChannel`."""
    seeds = np.asarray(seeds, dtype=np.int64)
    e = len(seeds)
    if len(settings) != e:
        raise ValueError(f"{len(settings)} settings for {e} seeds")
    ids = list(range(e)) if episodes is None else [int(i) for i in episodes]
    topo = task.topology
    on_step = None
    if observer is not None:
        for i in range(e):
            observer.on_episode_start(ids[i], int(seeds[i]),
                                      episode_settings(task, method, settings[i]))
        bits_hist: list[np.ndarray] = []
        wants_truth = getattr(observer, "wants_truth", True)

        wants_decisions = getattr(observer, "decisions", False) and hasattr(
            observer, "on_decisions")

        def on_step(s: StepView) -> None:
            bits_hist.append(s.tx.bits)
            _observe_step(observer, topo, s.out, s.tx, s.delivery, bits_hist, ids, s.t, run)
            if wants_decisions and s.received is not None:
                for i, rows in enumerate(decisions_of(task, s, seeds)):
                    observer.on_decisions(ids[i], s.t, rows)
            if wants_truth:
                for i, ep in enumerate(ids):
                    observer.on_truth(ep, s.t, truth_of(task, s.world, s.obs, s.actions, i, s.t))

    result = run_batch(task, method, settings, seeds, trace=trace, channel=channel,
                       on_step=on_step, policy=policy)
    if observer is not None:
        for i in range(e):
            observer.on_episode_end(ids[i], {k: float(v[i]) for k, v in result.scores.items()},
                                    {"messages_per_step": float(result.messages_per_step[i]),
                                     "payload_bits_per_step": float(
                                         result.payload_bits_per_step[i]),
                                     "wire_bytes_per_step": float(result.wire_bytes_per_step[i]),
                                     "sent_fraction": float(result.sent_fraction[i])})
    return result


def _observe_step(observer, topo: Topology, out, tx, delivery, bits_hist, ids, t, run) -> None:
    raw = getattr(observer, "_raw", True)
    keys = Keys(run)
    for i, ep in enumerate(ids):
        observer.on_transmit(ep, t, _Row(tx, i), topo)
        if raw:
            for li, c in zip(*np.nonzero(tx.reason[i] != rules.NOT_SENT), strict=True):
                s, r, m = topo.links[li]
                n = int(tx.n[i, li, c])
                msg = encode_data(sender=s, receiver=r, stamp=t, seq=t, copy=int(c), episode=ep,
                                  values=out.content[i, m, :n],
                                  encoding=_ENCODING.get(int(tx.bits[i, li, c]), Encoding.F32))
                observer.on_raw(keys.tx(s), msg, ep, t)
        observer.on_deliver(ep, t, _Row(delivery, i), topo)
        if raw:
            for li in np.nonzero(delivery.present[i])[0]:
                s, r, _ = topo.links[li]
                ss, c = int(delivery.send_step[i, li]), int(delivery.copy[i, li])
                k = int(delivery.kept[i, li])
                bits = int(bits_hist[ss][i, li, c])
                msg = encode_data(sender=s, receiver=r, stamp=ss, seq=ss, copy=c, episode=ep,
                                  values=delivery.content[i, li, :k],
                                  encoding=_ENCODING.get(bits, Encoding.F32))
                observer.on_raw(keys.rx(r), msg, ep, t)


class EmulatedClock:
    """``log_time`` of in-process recordings: episodes laid end to end in emulated time, one
    step = ``step_ms``; an episode occupies ``n_steps + 2`` slots (start, steps, end)."""

    def __init__(self, start_ns: int | None = None) -> None:
        self.start_ns = time.time_ns() if start_ns is None else start_ns
        self.next_ns = self.start_ns
        self.slots: dict[int, tuple[int, int, int]] = {}

    def add(self, episode: int, n_steps: int, step_ms: float) -> None:
        step_ns = int(round(step_ms * 1e6))
        self.slots[episode] = (self.next_ns, step_ns, n_steps)
        self.next_ns += (n_steps + 2) * step_ns

    def __call__(self, episode: int, step: int) -> int:
        base, step_ns, n_steps = self.slots[episode]
        if step == START_STEP:
            return base
        return base + (min(step, n_steps) + 1) * step_ns  # END_STEP -> slot n_steps + 1


def record_in_process(task: Task, method: Method, settings: Sequence[ChannelSettings],
                      seeds: Sequence[int], path: str | Path, *, batch: int = 64,
                      raw: bool = True, run: dict[str, Any] | None = None,
                      recorder: Recorder | None = None) -> list[BatchResult]:
    """Run and record ``len(seeds)`` episodes (episode ``i``: ``settings[i]``, ``seeds[i]``) in
    batches, writing the same records the networked proxy writes."""
    seeds = [int(s) for s in seeds]
    clock = EmulatedClock()
    for i, s in enumerate(settings):
        clock.add(i, task.n_steps, s.step_ms)
    meta = {"mode": "in-process", "task": task.name, "method": method.name,
            "seeds": seeds, "settings": [s.to_dict() for s in settings], **(run or {})}
    own = recorder is None
    rec = recorder or Recorder(path, run=meta, clock=clock, raw=raw)
    results = []
    try:
        for lo in range(0, len(seeds), batch):
            hi = min(lo + batch, len(seeds))
            results.append(run_episodes(task, method, list(settings[lo:hi]), seeds[lo:hi],
                                        observer=rec, episodes=range(lo, hi)))
    finally:
        if own:
            rec.close()
    return results


# --- the trace-driven channel ------------------------------------------------------------------

@dataclass
class Decisions:
    """One episode's recorded copies: link index, send step, copy, reason code, arrival."""

    link: np.ndarray
    step: np.ndarray
    copy: np.ndarray
    reason: np.ndarray
    arrival: np.ndarray

    @staticmethod
    def from_records(tx: list[dict], rx: list[dict], topology: Topology) -> Decisions:
        index = {S.link_name(s, r): i for i, (s, r, _) in enumerate(topology.links)}
        codes = {v: k for k, v in rules.REASONS.items()}
        rows: dict[tuple[int, int, int], list[int]] = {}
        for x in tx:
            li = index.get(x["link"])
            if li is None:
                raise ValueError(f"recorded link {x['link']} is not in the task's topology")
            rows[(li, x["step"], x["copy"])] = [codes[x["reason"]], x["arrival"]]
        # The handed copy's delivery step is the truth (realtime recordings: a timer's step).
        for x in rx:
            if x["event"] == "delivered" and x["send_step"] >= 0 and x["link"] in index:
                key = (index[x["link"]], x["send_step"], x["copy"])
                if key in rows:
                    rows[key] = [rules.IN_FLIGHT, x["step"]]
        if not rows:
            z = np.zeros(0, dtype=np.int64)
            return Decisions(z, z, z, z, z)
        k = np.array(list(rows), dtype=np.int64)
        v = np.array(list(rows.values()), dtype=np.int64)
        return Decisions(k[:, 0], k[:, 1], k[:, 2], v[:, 0], v[:, 1])


def realtime_arrivals(tx: list[dict], releases: list[tuple[int, int, int, int, int]],
                      obs_ns: list[int], step_ns: int, n_steps: int,
                      deadline: float | None = None) -> list[dict]:
    """Synthetic delivery records of a realtime episode: the step in which each copy the
    proxy released was first available to its receiver at an action deadline.

    ``obs_ns[s]`` is when step ``s``'s observations went out (the environment's tick: the
    truth of step ``s - 1``, or the episode start); an agent acts ``deadline`` of a step
    period later with what has arrived.  A copy released after the last deadline is never
    used; copies released again (stale repeats) count at their first release.
    """
    if deadline is None:
        from agentcomm.roles.realtime import DEADLINE as deadline  # noqa: N811
    due = [o + deadline * step_ns for o in obs_ns]
    sent = {(x["sender"], x["receiver"], x["step"] % 65536, x["copy"]): x for x in tx
            if x["event"] == "sent"}
    seen: set[tuple] = set()
    out = []
    for log_time, s, r, stamp, c in releases:
        key = (s, r, stamp, c)
        x = sent.get(key)
        if x is None or key in seen:
            continue
        seen.add(key)
        t = x["step"]
        while t < n_steps and due[t] < log_time:
            t += 1
        out.append({"link": x["link"], "step": t, "event": "delivered",
                    "send_step": x["step"], "copy": c})
    # In flight but never released (the episode ended first): never used.
    for key, x in sent.items():
        if key not in seen:
            out.append({"link": x["link"], "step": n_steps, "event": "delivered",
                        "send_step": x["step"], "copy": x["copy"]})
    return out


class TraceChannel(Channel):
    """A Channel whose loss and delay decisions come from ``decisions[e]`` where recorded."""

    def __init__(self, settings: Sequence[ChannelSettings], seeds, topology: Topology,
                 n_steps: int, copies: int, dim: int, decisions: Sequence[Decisions]) -> None:
        super().__init__(settings, seeds, topology, n_steps, copies, dim)
        lost = np.array(self.lost, dtype=bool, copy=True)
        delay = np.array(np.broadcast_to(self.delay, lost.shape), dtype=np.int64, copy=True)
        self.from_log = 0
        for e, d in enumerate(decisions):
            ok = (d.copy < self.copies) & (d.step < n_steps) & (d.step >= 0)
            li, st, c, r, a = d.link[ok], d.step[ok], d.copy[ok], d.reason[ok], d.arrival[ok]
            lost[e, li, st, c] = r == rules.DROP_LOSS
            fly = r == rules.IN_FLIGHT
            delay[e, li[fly], st[fly], c[fly]] = np.maximum(a[fly] - st[fly], 0)
            self.from_log += int(ok.sum())
        self.lost, self.delay = lost, delay
        # Re-derive what Channel.__init__ sized from the delays.
        self.max_delay = int(delay.max()) if delay.size else 0
        self.depth = self.max_delay + 1
        e, m = len(self.seeds), topology.n_messages
        self._direct = self.depth == 1 and self._identity_links
        self._ring = np.zeros((self.depth * e * m + 1 if not self._direct else 1, dim),
                              dtype=np.float32)
        self._current = self._ring[:0]
        self._zero_row = self.depth * e * m
