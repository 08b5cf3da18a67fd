"""Run a benchmark: every (task, method, condition, episode) of a :class:`BenchSettings`.

Episodes are deduplicated before they run: the level-0 condition of every swept dimension is
the same clean channel, and a method that never sends cannot be touched by the channel, so such
episodes are run once and their result is shared.  The rest are batched per task, method and
set of active impairments, so a batch applies only the rules it needs.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agentcomm.bench.conditions import BenchSettings, Condition
from agentcomm.bench.memory import keep_freed_memory
from agentcomm.bench.runner import BatchResult, run_batch
from agentcomm.methods import make_method
from agentcomm.metrics import npd, summarize
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.tasks.policy import make_policy

#: Largest batch of episodes stepped together (bounds memory; ~100 MB at CP sizes).
MAX_BATCH = 2048


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode's result: one row of ``results.csv``."""

    task: str
    method: str
    impairment: str
    level: int | None
    severity: float
    condition: str
    episode: int
    seed: int
    performance: float
    precision: float | None
    recall: float | None
    messages_per_step: float
    payload_bits_per_step: float
    wire_bytes_per_step: float
    sent_fraction: float
    # Timing fidelity of a realtime networked episode (agentcomm/protocol/fidelity.py); zero
    # and False in process and in lockstep, where no timer can be late.
    late_copies: int = 0
    late_actions: int = 0
    overrun_steps: int = 0
    max_lateness_ms: float = 0.0
    max_queue: int = 0
    timing_flagged: bool = False


@dataclass(frozen=True)
class SummaryRecord:
    """Per (task, method, condition): one row of ``summary.csv``."""

    task: str
    method: str
    impairment: str
    level: int | None
    severity: float
    condition: str
    n: int
    mean: float
    std: float
    ci95: float
    npd: float
    messages_per_step: float
    payload_bits_per_step: float
    wire_bytes_per_step: float


@dataclass
class BenchResults:
    settings: BenchSettings
    episodes: list[EpisodeRecord]
    summary: list[SummaryRecord]
    seconds: float = 0.0
    batches: int = 0
    unique_episodes: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def episodes_per_second(self) -> float:
        return len(self.episodes) / self.seconds if self.seconds else float("inf")


ProgressFn = Callable[[int, str], None]


@dataclass
class BatchJob:
    """One batch as plain data: everything a worker process needs to run it (the cluster
    ships these; :func:`run_job` runs one)."""

    task: str
    task_params: dict
    n_agents: int
    method: str
    method_params: dict
    channels: list[ChannelSettings]
    seeds: list[int]
    policy: str = "scripted"


def run_job(job: BatchJob) -> BatchResult:
    keep_freed_memory()  # a cluster worker runs batch after batch, as a local sweep does
    task = make_task(job.task, n_agents=job.n_agents, **job.task_params)
    method = make_method(job.method, **job.method_params)
    return run_batch(task, method, job.channels, job.seeds, policy=make_policy(job.policy))


class Executor:
    """Runs a list of :class:`BatchJob`; ``done(i, result)`` is called once per job, in any
    order (a cluster finishes them out of order; results are assembled by index, so the
    files do not depend on it)."""

    def run(self, jobs: list[BatchJob], done: Callable[[int, BatchResult], None]) -> None:
        raise NotImplementedError


@dataclass
class _Plan:
    task: str
    method: str
    key_of: dict
    keys: list
    chunks: list[list[int]]


def unique_episodes(channels: list[ChannelSettings], seeds: list[int]
                    ) -> tuple[dict[tuple[int, int], int], list[tuple[ChannelSettings, int]]]:
    """The distinct episodes of a task and method: ``channels[ci]`` is the channel of
    condition ``ci``; returns ``key_of[(ci, e)]``, the index of episode ``e`` of condition
    ``ci`` in ``keys``, the distinct (channel, seed) pairs in first-seen order.  The one
    definition of "the same episode" for ``run_bench`` and the networked plan
    (agentcomm.protocol.plan).  Channels are compared once per condition, not once per
    episode: hashing a settings object costs more than the rest of this loop."""
    key_of: dict[tuple[int, int], int] = {}
    unique: dict[tuple[int, int], int] = {}
    channel_id: dict[ChannelSettings, int] = {}
    first: list[ChannelSettings] = []
    for ci, ch in enumerate(channels):
        c = channel_id.setdefault(ch, len(channel_id))
        if c == len(first):
            first.append(ch)
        for e, seed in enumerate(seeds):
            key_of[(ci, e)] = unique.setdefault((c, seed), len(unique))
    return key_of, [(first[c], seed) for c, seed in unique]


def run_bench(settings: BenchSettings, progress: ProgressFn | None = None,
              executor: Executor | None = None) -> BenchResults:
    """Run every episode of ``settings``; ``progress(n_done, label)`` is called per batch.

    ``executor`` runs the batches elsewhere (``agentcomm.bench.cluster``: a Dask cluster);
    without one they run here, in order.  Either way every batch is a pure function of its
    channels and seeds, so the results are the same.
    """
    started = time.perf_counter()
    keep_freed_memory()  # (bench/memory.py: a step's arrays reuse freed blocks, no faults)
    conditions = settings.conditions()
    labels = [c.label for c in conditions]
    seeds = settings.seeds()
    records: list[EpisodeRecord] = []
    batches = unique_total = 0
    policy = make_policy(settings.policy)
    plans: list[_Plan] = []
    objects: dict[tuple[str, str], tuple] = {}
    for task_name in settings.tasks:
        task = make_task(task_name, n_agents=settings.n_agents,
                         **settings.task_params.get(task_name, {}))
        for method_name in settings.methods:
            method = make_method(method_name, **settings.method_params.get(method_name, {}))
            # A silent method sees one channel only.
            quiet = ChannelSettings(step_ms=settings.channel.step_ms)
            key_of, keys = unique_episodes(
                [quiet if method.copies == 0 else c.channel for c in conditions], seeds)
            limit = batch_limit(task)
            chunks = [group[lo : lo + limit] for group in _groups(keys)
                      for lo in range(0, len(group), limit)]
            plans.append(_Plan(task_name, method_name, key_of, keys, chunks))
            objects[(task_name, method_name)] = (task, method)
            unique_total += len(keys)
    flat = [(p, chunk) for p in plans for chunk in p.chunks]
    perf: dict[tuple[int, int], tuple[BatchResult, int]] = {}
    index = {id(p): k for k, p in enumerate(plans)}

    def done(n: int, res: BatchResult) -> None:
        p, chunk = flat[n]
        for j, i in enumerate(chunk):
            perf[(index[id(p)], i)] = (res, j)
        if progress:
            progress(len(chunk), f"{p.task} {p.method}")

    if executor is None:
        for n, (p, chunk) in enumerate(flat):
            task, method = objects[(p.task, p.method)]
            done(n, run_batch(task, method, [p.keys[i][0] for i in chunk],
                              [p.keys[i][1] for i in chunk], policy=policy))
    else:
        executor.run([BatchJob(p.task, dict(settings.task_params.get(p.task, {})),
                               settings.n_agents, p.method,
                               dict(settings.method_params.get(p.method, {})),
                               [p.keys[i][0] for i in chunk], [p.keys[i][1] for i in chunk],
                               settings.policy)
                      for p, chunk in flat], done)
    batches = len(flat)
    columns: dict[int, dict[str, list]] = {}  # per batch result, its columns as Python floats
    for k, p in enumerate(plans):
        for ci, cond in enumerate(conditions):
            for e, seed in enumerate(seeds):
                res, j = perf[(k, p.key_of[(ci, e)])]
                col = columns.get(id(res))
                if col is None:
                    col = columns[id(res)] = _columns(res)
                records.append(_record_of(p.task, p.method, cond, labels[ci], e, seed, col, j))
    summary = summarize_records(records)
    # A design's rows carry every dimension's level (results.csv): keep each label's channel.
    extra = ({"channels": {c.label: c.channel for c in conditions}}
             if settings.design is not None else {})
    return BenchResults(settings, records, summary, time.perf_counter() - started, batches,
                        unique_total, extra)


def batch_limit(task) -> int:
    """Episodes per batch: :data:`MAX_BATCH` at the published sizes (up to 12 links), fewer
    for larger teams so memory stays bounded (CP with 32 agents has 992 links).  Results do
    not depend on it (batch invariance)."""
    return max(16, MAX_BATCH * 12 // max(task.topology.n_links, 12))


def _groups(keys: list[tuple]) -> list[list[int]]:
    """Indices of unique episodes grouped by which impairments are active (clean episodes join
    the largest group: a clean episode costs the same in any batch)."""
    by: dict[frozenset, list[int]] = defaultdict(list)
    # A few channel objects, each with many seeds: looked up by identity (equal objects have
    # equal active sets), which is far cheaper than hashing the settings every time.
    active: dict[int, frozenset] = {}
    for i, (ch, _) in enumerate(keys):
        a = active.get(id(ch))
        if a is None:
            a = active[id(ch)] = frozenset(k for k in ch.active() if k != "step_ms")
        by[a].append(i)
    clean = by.pop(frozenset(), [])
    groups = sorted(by.values(), key=len, reverse=True)
    if groups:
        groups[0] = sorted(groups[0] + clean)
    elif clean:
        groups = [clean]
    return groups


#: The per-episode columns of a batch result that make a record (scores may lack some).
_COLUMNS = ("performance", "precision", "recall", "messages_per_step", "payload_bits_per_step",
            "wire_bytes_per_step", "sent_fraction")


def _columns(res: BatchResult) -> dict[str, list]:
    """A batch result's record columns as lists of Python floats (one ``tolist`` per column
    instead of one ``float()`` per value: the same numbers); absent scores are None."""
    n = len(res.sent_fraction)
    out = {}
    for key in _COLUMNS:
        values = res.scores.get(key) if key in ("performance", "precision", "recall") \
            else getattr(res, key)
        out[key] = ([None] * n if values is None
                    else np.asarray(values, dtype=np.float64).tolist())
    return out


def _opt(scores: dict[str, np.ndarray], key: str, j: int) -> float | None:
    return float(scores[key][j]) if key in scores else None


def _record(task: str, method: str, cond: Condition, label: str, e: int, seed: int, res,
            j: int) -> EpisodeRecord:
    """Episode ``j`` of batch result ``res`` as a record, alone (the sweep turns each result
    into columns once and uses :func:`_record_of`: the same values)."""
    s = res.scores
    return EpisodeRecord(
        task=task, method=method, impairment=cond.impairment, level=cond.level,
        severity=cond.severity, condition=label, episode=e, seed=seed,
        performance=float(s["performance"][j]), precision=_opt(s, "precision", j),
        recall=_opt(s, "recall", j), messages_per_step=float(res.messages_per_step[j]),
        payload_bits_per_step=float(res.payload_bits_per_step[j]),
        wire_bytes_per_step=float(res.wire_bytes_per_step[j]),
        sent_fraction=float(res.sent_fraction[j]))


def _record_of(task: str, method: str, cond: Condition, label: str, e: int, seed: int,
               col: dict[str, list], j: int) -> EpisodeRecord:
    return EpisodeRecord(
        task=task, method=method, impairment=cond.impairment, level=cond.level,
        severity=cond.severity, condition=label, episode=e, seed=seed,
        performance=col["performance"][j], precision=col["precision"][j],
        recall=col["recall"][j], messages_per_step=col["messages_per_step"][j],
        payload_bits_per_step=col["payload_bits_per_step"][j],
        wire_bytes_per_step=col["wire_bytes_per_step"][j],
        sent_fraction=col["sent_fraction"][j])


def summarize_records(records: list[EpisodeRecord]) -> list[SummaryRecord]:
    """Mean, std, 95 % CI and NPD per (task, method, impairment, level, condition).

    NPD is measured against the same task and method's level-0 (clean) condition of the same
    dimension, or the clean reference for fixed conditions.
    """
    groups: dict[tuple, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        groups[(r.task, r.method, r.impairment, r.level, r.condition)].append(r)
    clean: dict[tuple, float] = {}
    for (task, method, imp, level, _), rs in groups.items():
        if level == 0:
            clean[(task, method, imp)] = float(np.mean([r.performance for r in rs]))
            if imp == "clean":
                clean.setdefault((task, method, None), clean[(task, method, imp)])
    out = []
    for (task, method, imp, level, cond), rs in groups.items():
        s = summarize([r.performance for r in rs])
        p0 = clean.get((task, method, imp) if level is not None else (task, method, "clean"))
        out.append(SummaryRecord(
            task=task, method=method, impairment=imp, level=level, severity=rs[0].severity,
            # One episode estimates no spread: NaN (written as nan, shown as n/a), never 0.
            condition=cond, n=s.n, mean=s.mean, std=s.std if s.n > 1 else math.nan,
            ci95=s.ci95 if s.n > 1 else math.nan,
            npd=npd(p0, s.mean) if p0 is not None else math.nan,
            messages_per_step=float(np.mean([r.messages_per_step for r in rs])),
            payload_bits_per_step=float(np.mean([r.payload_bits_per_step for r in rs])),
            wire_bytes_per_step=float(np.mean([r.wire_bytes_per_step for r in rs]))))
    return out
